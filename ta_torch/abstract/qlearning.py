"""Algorithm 1 of the paper (SPEC section 5): MAXQ completion values learned by cars running options on the track.

Thousands of cars drive at once, each following one option at a time. When option ``g`` chosen at ``(k, c)`` ends
in ``(k + 1, c')`` at ``s'``:

    C(k, c, g) <- (1 - alpha) C(k, c, g) + alpha * min_g' [V_g'(f_{k+1}(s')) + C(k + 1, c', g')]

with ``C = 0`` past the finish, and ``failure_cost`` for an option cut off. Cars that end options of one
``(k, c, g)`` in the same batched step are reduced to the **mean** of their targets (explicitly, over the distinct
entries), which then counts as that many updates.

Where this learner departs from a plain reading of the paper, to converge within a budget of a few seconds:
- **Step size by visits.** The ``n``-th update of an entry uses ``alpha_n = max(alpha, 1 / n)``: the running mean
  of its targets at first, a constant step size later.
- **Known targets only.** The ``min_g'`` of a target runs over the entries some car has already updated: an
  untouched entry's 0 would be an optimistic target (SPEC section 4). A car whose next cell has no known option
  yet teaches nothing.
- **Where and how cars explore: three phases** (``AbstractQLearning``). Cars first explore from the start with
  random options and record the entry states they meet, a few per (tile, cell). Then a frontier moves from the
  last tile to the first: from every recorded entry state of the frontier tile, cars run every option that can
  finish in time, once each, so that each tile learns from the already learned tile after it (Q-learning is
  off-policy: the target's ``min`` does not depend on how options were chosen). Last, laps from the start with
  a decaying epsilon move the values toward the entry states the greedy policy meets. Every option runs on the
  track; the update is the one above.
- **Stuck options are cut off early**, as in the DP: an option still running ``stuck_slack`` steps after its true
  cost predicts (or at ``option_step_limit``) fails.
- **Never optimistic afterwards.** The learned policy reads, for an entry no car ever updated, the worst value of
  that option over the tile's other cells, or the failure cost (``base.fill_unseen``), not the starting 0.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import torch

from ta_torch.abstract.base import AbstractError, AbstractResult, check_settings, fill_unseen
from ta_torch.abstract.steps import Cars, Steps, make_steps, option_scores
from ta_torch.errors import check_rates
from ta_torch.executor import OptionExecutor
from ta_torch.frames import TrackFrames
from ta_torch.learners.result import no_log
from ta_torch.options import OptionLibrary
from ta_torch.policy import AbstractPolicy
from ta_torch.sim import start_states
from ta_torch.threads import torch_threads
from ta_torch.track import Track

# the learning curve (``finishes``, ``car_steps_per_s``): a point at each of the first CURVE_STEPS batched steps, then
# every CURVE_STEPS-th: a run of a few dozen steps draws a curve, a long one a point every CURVE_STEPS steps
CURVE_STEPS = 100


class EntryBuffers:
    """Up to ``size`` entry states of every (tile, cell) of a track, the first ones recorded as cars enter tiles, with
    the true costs of every option there (computed once, when the car entered).

    Attributes:
        state: ``(K, n_cells, size, 4)`` float64 world states; costs: ``(K, n_cells, size, G)`` float32 true costs
            ``V_g(f_k(s))``; filled: ``(K, n_cells)`` long slots in use.
    """

    def __init__(self, n_tiles: int, n_cells: int, size: int, n_goals: int):
        self.size, self.n_cells, self.n_goals = size, n_cells, n_goals
        self.state = torch.zeros(n_tiles, n_cells, size, 4, dtype=torch.float64)
        self.costs = torch.zeros(n_tiles, n_cells, size, n_goals, dtype=torch.float32)
        self.filled = torch.zeros(n_tiles, n_cells, dtype=torch.long)

    def record(self, state: torch.Tensor, tile: torch.Tensor, cell: torch.Tensor, costs: torch.Tensor) -> None:
        """Keep entries ``(N, 4), (N,), (N,)`` and their true costs ``(N, G)`` in their (tile, cell)'s free slots.
        Cars entering one (tile, cell) in the same step take consecutive free slots by their rank (a stable sort);
        the ones beyond the last slot are dropped (the torch path; the compiled path: ``fused.AlgorithmOne``)."""
        group = tile * self.n_cells + cell
        order = torch.argsort(group, stable=True)
        group = group.index_select(0, order)
        slot = self.filled.view(-1).index_select(0, group) + torch.arange(len(group)) - torch.searchsorted(
            group, group, side="left")
        keep = (slot < self.size).nonzero().flatten()
        order, group, slot = order.index_select(0, keep), group.index_select(0, keep), slot.index_select(0, keep)
        flat = group * self.size + slot  # distinct (group, slot) pairs
        self.state.view(-1, 4).index_copy_(0, flat, state.index_select(0, order))
        self.costs.view(-1, self.n_goals).index_copy_(0, flat, costs.index_select(0, order))
        self.filled.view(-1).index_add_(0, group, torch.ones_like(group))

    def fewest_entries(self) -> int:
        """The fewest entries recorded in a tile after the first (whose one entry is the start state)."""
        per_tile = self.filled[1:].sum(1)
        return int(per_tile.min()) if len(per_tile) else self.size

    def entries(self, tile: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Every recorded entry of ``tile``: ``(state (m, 4), cell (m,), costs (m, G))``."""
        used = torch.arange(self.size)[None, :] < self.filled[tile][:, None]  # (n_cells, size)
        cell = torch.arange(self.n_cells)[:, None].expand_as(used)[used]
        return self.state[tile][used], cell, self.costs[tile][used]

    def sample(self, n: int, gen: torch.Generator, low: int = 0
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``n`` recorded entries of tiles ``>= low``, uniform over their slots in use: ``(state (n, 4), tile (n,),
        cell (n,), costs (n, G))``. There is always one: tile 0's start state is recorded first (``_Run``)."""
        used = (torch.arange(self.size)[None, None, :] < self.filled[low:, :, None]).reshape(-1).nonzero().flatten()
        flat = used[torch.randint(0, len(used), (n,), generator=gen)] + low * self.n_cells * self.size
        group = torch.div(flat, self.size, rounding_mode="floor")
        return (self.state.view(-1, 4).index_select(0, flat), torch.div(group, self.n_cells, rounding_mode="floor"),
                torch.remainder(group, self.n_cells), self.costs.view(-1, self.n_goals).index_select(0, flat))

    def in_use(self, low: int = 0) -> int:
        """The slots in use in tiles ``>= low``."""
        return int(self.filled[low:].sum())

    def front(self) -> int:
        """The last tile with a recorded entry."""
        return int((self.filled.sum(1) > 0).nonzero().max())


@dataclass
class AbstractQLearning:
    """Algorithm 1 with up to ``n_cars`` cars at once, in three phases of batched steps (module docstring):

    1. *explore*: ``explore_cars`` cars drive from the start with options chosen epsilon-greedily (``epsilon_explore``),
       restarting at the start (``start_share``) or at a recorded entry, until every tile has ``min_entries``
       recorded entry states (at most ``explore_steps`` steps); ``samples_per_cell`` entries are kept per cell;
    2. *sweep*: from the last tile to the first, every option that can finish in time is run once from every
       recorded entry of the tile (``n_cars`` at a time);
    3. *laps*: ``lap_steps`` steps of ``n_cars`` laps from the start, epsilon decaying from ``epsilon_start`` to
       ``epsilon_end``.

    Attributes:
        n_cars: cars driving at once in the sweep and the laps; explore_cars: while exploring.
        explore_steps, min_entries, samples_per_cell, lap_steps: the phases above.
        alpha: the floor of the step size of the completion update (``alpha_n = max(alpha, 1 / n)``).
        epsilon_explore: option exploration while exploring; epsilon_start, epsilon_end: in the laps.
        start_share: share of the explore phase's restarts at the SPEC start state (the others at recorded entries).
        option_step_limit: an option still running after this many steps is cut off and fails.
        stuck_slack: ... and so is one running this many steps longer than its true cost predicts.
        prune_margin: the sweep does not run options slower than the fastest from an entry by more than this (steps;
            None: it runs them all).
        lap_step_limit: a car driving longer than this since its restart restarts (its last option fails).
        failure_cost: cost recorded for a failed option.
        seed: seed of the stage's ``torch.Generator``.
        threads: torch threads for this stage (None: leave them as they are). Its batches are a few thousand cars:
            a second thread mostly spins, nearly doubling the stage's CPU time for the same wall time (README,
            Choices).

    The defaults ``explore_cars=512`` and ``sweep_lag=0.5`` were chosen on the tuning tracks (``tune_random``: mean
    regret 3.7%, max 4.5% over its 10 tracks, against 4.0% and 5.9% with 2048 and 0.1; a third fewer batched steps,
    half the car-steps), never on m1-m4 or the benchmark; ``sweep_options=5`` (was 8) there too, for speed: mean
    regret 3.95%, max 4.9%, with 30% fewer car-steps.
    """

    n_cars: int = 8192
    explore_cars: int = 512
    explore_steps: int = 600
    explore_window: int = 2
    min_entries: int = 24
    samples_per_cell: int = 4
    lap_steps: int = 0
    alpha: float = 0.1
    epsilon_explore: float = 0.5
    epsilon_start: float = 0.2
    epsilon_end: float = 0.0
    start_share: float = 0.2
    option_step_limit: int = 100
    stuck_slack: int = 3
    prune_margin: float | None = None
    sweep_options: int | None = 5
    sweep_lag: float = 0.5
    lap_step_limit: int = 2000
    failure_cost: float = 1000.0
    seed: int = 0
    threads: int | None = 1

    def __post_init__(self):
        check_settings(self, ("n_cars", "explore_cars", "explore_window", "min_entries", "samples_per_cell",
                              "option_step_limit", "stuck_slack", "lap_step_limit"))
        for key in ("explore_steps", "lap_steps"):
            value = getattr(self, key)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise AbstractError(f"abstract.{key} must be an integer >= 0; got {value!r}")
        check_rates("abstract", self, AbstractError)
        options = self.sweep_options
        if options is not None and (not isinstance(options, int) or isinstance(options, bool) or options < 0):
            raise AbstractError(f"abstract.sweep_options must be null or an integer >= 0; got {options!r}")
        for key in ("epsilon_explore", "start_share"):
            if not 0 <= getattr(self, key) <= 1:
                raise AbstractError(f"abstract.{key} must be in [0, 1]; got {getattr(self, key)!r}")

    @property
    def model_settings(self) -> None:
        """Algorithm 1 runs its options on the track: it reads no stored option model."""
        return None

    def describe(self) -> dict:
        return {"name": "qlearning", **asdict(self)}

    def learn(self, track: Track, library: OptionLibrary, model=None, log=no_log) -> AbstractResult:
        with torch_threads(self.threads):
            return self._learn(track, library, log)

    def _learn(self, track: Track, library: OptionLibrary, log) -> AbstractResult:
        run = _Run(self, track, library, log)
        cars = run.restart(*run.at_start(self.explore_cars), self.epsilon_explore)
        explored = 0
        while explored < self.explore_steps and run.buffers.fewest_entries() < self.min_entries:
            cars = run.drive(cars, self.epsilon_explore, run.near_front, record=True)
            explored += 1
        run.sweep()
        cars = run.restart(*run.at_start(self.n_cars), self.epsilon_start)
        for i in range(self.lap_steps):
            epsilon = self.epsilon_start + (self.epsilon_end - self.epsilon_start) * i / max(self.lap_steps - 1, 1)
            cars = run.drive(cars, epsilon, run.at_start)
        return AbstractResult(run.policy(), {**run.stats, "explore_steps": explored})


class _Run:
    """The tables and counters of one ``AbstractQLearning.learn``."""

    def __init__(self, learner: AbstractQLearning, track: Track, library: OptionLibrary, log):
        self.learner, self.track, self.log = learner, track, log
        self.gen = torch.Generator().manual_seed(learner.seed)
        self.executor = OptionExecutor(library, TrackFrames(track))
        self.sizes = (track.n_tiles, library.partition.n_cells, library.n_goals)
        self.completion = torch.zeros(*self.sizes, dtype=torch.float32)
        self.counts = torch.zeros(self.completion.numel(), dtype=torch.float32)
        self.buffers = EntryBuffers(track.n_tiles, library.partition.n_cells, learner.samples_per_cell, library.n_goals)
        start, tile = start_states(track, 1)
        self.start_costs = self.executor.true_costs(start, tile)  # (1, G): every restart at the start reads them
        # the batched steps, on the compiled path (numba) where the executor's step is compiled, else in torch: the
        # same numbers and draws, bit for bit; chosen here, once
        self.steps: Steps = make_steps(self.executor, library.partition, self.completion, self.counts, learner)
        self.steps.record_entries(self.buffers, *self.at_start(1))  # tile 0's one entry
        self.stats = {"finishes": 0, "options": 0, "failed_options": 0, "car_steps": 0, "batched_steps": 0}
        self.t0 = time.perf_counter()

    @property
    def fused(self):
        """The compiled batched step (``fused.AlgorithmOne``) where this run is on the compiled path, else None."""
        return self.steps.fused

    # -- where cars (re)start: (state (m, 4), tile (m,), cell (m,), true costs (m, G)) --

    def at_start(self, m: int):
        state, tile = start_states(self.track, m)
        return state, tile, torch.zeros(m, dtype=torch.long), self.start_costs.expand(m, -1)

    def near_front(self, m: int):
        """At the start (``start_share``), else at a recorded entry of the ``explore_window`` tiles before the
        exploration front (the last tile reached), so that the front moves on at the speed of a car."""
        low = max(0, self.buffers.front() - self.learner.explore_window + 1)
        return self.steps.sample_entries(self.buffers, low, m, self.gen, self.at_start)

    # -- options --

    def _scores(self, state, tile, cell, costs=None) -> tuple[torch.Tensor, torch.Tensor]:
        """``V_g(s) + C(k, c, g)`` and ``V_g(s)`` of every option for cars at ``state`` entering ``tile`` through
        ``cell``, each ``(M, G)`` (``costs``: the true costs ``V_g(s)`` where known already)."""
        return option_scores(self.executor, self.completion, state, tile, cell, costs)

    def _limit(self, costs: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """The step at which option ``goal`` is cut off: ``stuck_slack`` steps after its true cost, at most the
        limit."""
        return self.steps.limits(costs, goal)

    def _choose(self, scores: torch.Tensor, costs: torch.Tensor, epsilon: float) -> torch.Tensor:
        """Epsilon-greedy options ``(M,)``; exploration is uniform over the options that can finish in time: an
        exploring car draws one uniform ``u`` and takes the ``floor(u n)``-th of its ``n`` such options (option 0
        where there is none)."""
        explore = (torch.rand(len(scores), generator=self.gen) < epsilon).nonzero().flatten()
        pick = torch.rand(len(explore), generator=self.gen)
        return self.steps.choose(scores, costs, explore, pick)

    def restart(self, state, tile, cell, costs, epsilon: float) -> Cars:
        scores, costs = self._scores(state, tile, cell, costs)
        goal = self._choose(scores, costs, epsilon)
        zeros = torch.zeros(len(tile), dtype=torch.long)
        return Cars(state, tile, cell, goal, self._limit(costs, goal), zeros, zeros.clone())

    def _step(self, cars: Cars):
        """One batched step of ``cars`` (``Steps.step``); updates the completion values of the options that ended
        and the counters. Returns the step's result, the cars entering their next tile (``going``), their cells there
        and their scores and costs."""
        out, failed, going, new_cell, scores, costs, counts = self.steps.step(cars)
        self._count(*counts, len(cars.tile))
        return out, failed, going, new_cell, scores, costs

    def _count(self, finished: int, failed: int, ended: int, cars: int) -> None:
        st = self.stats
        st["finishes"] += finished
        st["failed_options"] += failed
        st["options"] += ended
        st["car_steps"] += cars
        st["batched_steps"] += 1
        if st["batched_steps"] <= CURVE_STEPS or st["batched_steps"] % CURVE_STEPS == 0:
            self.log("finishes", st["finishes"], st["batched_steps"])
            self.log("car_steps_per_s", st["car_steps"] / (time.perf_counter() - self.t0), st["batched_steps"])

    def drive(self, cars: Cars, epsilon: float, restart, record: bool = False) -> Cars:
        """One step of cars that go on from option to option; those that finish or fail restart (``restart(m)``)."""
        out, failed, going, new_cell, scores, costs = self._step(cars)
        cars.state, cars.tile = out.state, out.tile.clone()
        if len(going):
            if record:
                self.steps.record_entries(self.buffers, cars.state.index_select(0, going),
                                          cars.tile.index_select(0, going), new_cell, costs)
            goal = self._choose(scores, costs, epsilon)
            self.steps.assign_going(cars, going, new_cell, goal, self._limit(costs, goal))
        again = (out.finished | failed).nonzero().flatten()
        if len(again):
            self.steps.assign_restart(cars, again, self.restart(*restart(len(again)), epsilon))
        return cars

    def landing_values(self, k: int) -> torch.Tensor:
        """``(n_cells,)``: the least learned value ``min_g' V_g'(s) + C(k, c, g')`` over tile ``k``'s recorded entries
        ``s`` in each cell ``c`` (over known entries only; ``inf`` for a cell with none). Past the last tile: 0."""
        n_tiles, n_cells, _ = self.sizes
        if k >= n_tiles:
            return torch.zeros(n_cells)
        state, cell, costs = self.buffers.entries(k)
        scores, _ = self._scores(state, torch.full((len(cell),), k, dtype=torch.long), cell, costs)
        known = self.counts.view(self.sizes)[k, cell] > 0
        value = scores.masked_fill(~known, float("inf")).amin(1)
        return torch.full((n_cells,), float("inf")).scatter_reduce_(0, cell, value, reduce="amin")

    def _jobs(self, k: int) -> Cars:
        """Cars that each run one option once from a recorded entry of tile ``k``: the ``sweep_options`` options that
        look best from the entry, ranked by ``V_g(s)`` plus the value of landing in goal cell ``g`` of the next tile
        (``landing_values``), among those that can finish in time and are at most ``prune_margin`` steps slower than
        the fastest."""
        lrn = self.learner
        state, cell, costs = self.buffers.entries(k)
        tile = torch.full((len(cell),), k, dtype=torch.long)
        runnable = costs < lrn.option_step_limit
        if lrn.prune_margin is not None:  # options much slower from here than the fastest are not run
            runnable &= costs <= costs.amin(1, keepdim=True) + lrn.prune_margin
        if lrn.sweep_options is not None:
            rank = (costs + self.landing_values(k + 1)[None, :]).masked_fill(~runnable, float("inf"))
            best = rank.argsort(dim=1, stable=True)[:, :lrn.sweep_options]
            runnable &= torch.zeros_like(runnable).scatter_(1, best, True) & torch.isfinite(rank)
        entry, goal = runnable.nonzero(as_tuple=True)
        zeros = torch.zeros(len(goal), dtype=torch.long)
        return Cars(state[entry], tile[entry], cell[entry], goal, self._limit(costs[entry], goal), zeros, zeros.clone())

    def sweep(self) -> None:
        """From the last tile to the first, each tile's jobs (``_jobs``); a tile's jobs start once at most
        ``sweep_lag`` of the next tile's are still running (the slowest options, which rarely set the targets), and
        the cars run their one option to its end (a loop over time, batched over every running job)."""
        lrn = self.learner
        if lrn.sweep_options == 0:
            return
        k = self.sizes[0] - 1
        cars = self._jobs(k)
        launched = len(cars.tile)
        while len(cars.tile) or k > 0:
            while k > 0 and int((cars.tile == k).sum()) <= lrn.sweep_lag * launched:
                k -= 1
                jobs = self._jobs(k)
                launched = len(jobs.tile)
                cars = Cars(*(torch.cat([getattr(cars, f), getattr(jobs, f)]) for f in cars.__dataclass_fields__))
            if not len(cars.tile):
                continue
            out, failed, *_ = self._step(cars)
            cars.state, cars.tile = out.state, out.tile
            cars = cars.take((~(out.advanced | out.finished | failed)).nonzero().flatten())

    def policy(self) -> AbstractPolicy:
        """The learned completion values, unvisited entries filled pessimistically (``base.fill_unseen``)."""
        seen = (self.counts > 0).view(self.sizes)
        for k in range(self.sizes[0]):  # a loop over tiles
            self.completion[k] = fill_unseen(self.completion[k], seen[k], self.learner.failure_cost)
        self.stats["entries_updated"] = int(seen.sum())
        self.stats["car_steps_per_s"] = self.stats["car_steps"] / max(time.perf_counter() - self.t0, 1e-9)
        return AbstractPolicy(self.completion, self.executor)
