"""Algorithm 1 of the paper (SPEC section 5): MAXQ completion values learned by cars running options on the track.

Thousands of cars drive at once, each following one option at a time, epsilon-greedy over the options of its tile.
When option ``g`` chosen at ``(k, c)`` ends in ``(k + 1, c')`` at ``s'``:

    C(k, c, g) <- (1 - alpha) C(k, c, g) + alpha * min_g' [V_g'(f_{k+1}(s')) + C(k + 1, c', g')]

with ``C = 0`` past the finish, and ``failure_cost`` for an option cut off at the step limit. Cars that end options
of one ``(k, c, g)`` in the same batched step are reduced to the **mean** of their targets (explicitly, over the
distinct entries), which then counts as that many updates.

Where this learner departs from a plain reading of the paper, to converge within a budget of a few seconds:
- **Step size by visits.** The ``n``-th update of an entry uses ``alpha_n = max(alpha, 1 / n)``: a running mean
  of the targets at first, a constant step size later (so that early, optimistic targets are forgotten).
- **Where cars start.** A car restarts (after finishing, or when an option fails) at the SPEC start state with
  probability ``start_share``; otherwise at an entry state recorded earlier on this track: every car that enters a
  tile writes its state and cell into that tile's buffer of the last ``buffer`` entries, and a restarting car
  picks a tile uniformly among those with entries, then one of its entries. The options it then runs still run
  on the track; the update is the one above.
- **Hopeless options are not explored.** An option whose true cost from the car's state is at least the step limit
  cannot finish in time; exploration picks uniformly among the others.
- **Never optimistic afterwards.** The learned policy reads, for an entry no car ever updated, the worst value of
  that option over the tile's other cells, or the failure cost (``base.fill_unseen``), not the starting 0.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import torch

from ta_torch.abstract.base import AbstractError, AbstractResult, check_settings, fill_unseen
from ta_torch.errors import check_rates
from ta_torch.frames import TrackFrames
from ta_torch.learners.base import no_log
from ta_torch.options import OptionExecutor, OptionLibrary
from ta_torch.policy import AbstractPolicy
from ta_torch.sim import start_states
from ta_torch.track import Track


def update_means_(values: torch.Tensor, counts: torch.Tensor, entry: torch.Tensor, target: torch.Tensor,
                  alpha: float) -> None:
    """One batched Algorithm 1 update, in place, over flat tables ``values, counts (E,)``.

    The cars' ``target (N,)`` at entries ``entry (N,)`` (repeated entries allowed) are reduced per distinct entry
    to their mean ``m`` and number ``h``; the entry moves by ``max(alpha, h / (n + h)) * (m - value)`` where ``n`` is
    its earlier count: the exact running mean while ``1 / n`` exceeds ``alpha``.
    """
    unique, inverse = torch.unique(entry, return_inverse=True)
    hits = torch.zeros(len(unique), dtype=values.dtype).index_add_(0, inverse, torch.ones_like(target))
    mean = torch.zeros(len(unique), dtype=values.dtype).index_add_(0, inverse, target) / hits
    before = counts.index_select(0, unique)
    step = torch.clamp(hits / (before + hits), min=alpha)
    old = values.index_select(0, unique)
    values.index_copy_(0, unique, old + step * (mean - old))  # distinct indices: a plain write
    counts.index_copy_(0, unique, before + hits)


class EntryBuffers:
    """The last ``size`` entry states of every tile of a track, recorded as cars enter tiles.

    Attributes:
        state: ``(K, size, 4)`` float64 world states; cell: ``(K, size)`` long entry cells;
        written: ``(K,)`` long entries written so far (slots ``written % size`` are overwritten in turn).
    """

    def __init__(self, n_tiles: int, size: int):
        self.size = size
        self.state = torch.zeros(n_tiles, size, 4, dtype=torch.float64)
        self.cell = torch.zeros(n_tiles, size, dtype=torch.long)
        self.written = torch.zeros(n_tiles, dtype=torch.long)

    def record(self, state: torch.Tensor, tile: torch.Tensor, cell: torch.Tensor) -> None:
        """Write entries ``(N, 4), (N,), (N,)``. Cars entering one tile in the same step take consecutive slots (the
        rank of each within its tile, from a stable sort); beyond ``size`` of them the first ``size`` are kept."""
        order = torch.argsort(tile, stable=True)
        tile, state, cell = tile[order], state[order], cell[order]
        rank = torch.arange(len(tile)) - torch.searchsorted(tile, tile, side="left")
        keep = rank < self.size
        tile, state, cell, rank = tile[keep], state[keep], cell[keep], rank[keep]
        slot = torch.remainder(self.written.index_select(0, tile) + rank, self.size)
        flat = tile * self.size + slot  # distinct: (tile, rank) pairs are distinct and rank < size
        self.state.view(-1, 4).index_copy_(0, flat, state)
        self.cell.view(-1).index_copy_(0, flat, cell)
        self.written.index_add_(0, tile, torch.ones_like(tile))

    def sample(self, n: int, gen: torch.Generator, low: int = 0,
               high: int | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None:
        """``n`` recorded entries of tiles in ``[low, high)``: a tile uniform among those with entries, then one of its
        entries uniformly; ``(state (n, 4), tile (n,), cell (n,))``, or None while no such tile has any."""
        filled = (self.written[low:high] > 0).nonzero().flatten() + low
        if len(filled) == 0:
            return None
        tile = filled[torch.randint(0, len(filled), (n,), generator=gen)]
        available = self.written.index_select(0, tile).clamp(max=self.size)
        slot = (torch.rand(n, generator=gen, dtype=torch.float64) * available).long()
        flat = tile * self.size + slot
        return self.state.view(-1, 4).index_select(0, flat), tile, self.cell.view(-1).index_select(0, flat)


@dataclass
class AbstractQLearning:
    """Algorithm 1 with ``n_cars`` cars at once (see the module docstring), in three phases of batched steps:

    1. *explore*: cars drive from the start with uniformly random options (among those that can finish in time),
       restarting at the start or at a recorded entry, until every tile has ``min_entries`` recorded entry states
       (at most ``explore_steps`` steps);
    2. *sweep*: a frontier moves from the last tile to the first, ``steps_per_tile`` steps each; a car restarts at
       a recorded entry of a tile in ``[frontier, frontier + window)`` and runs ``window`` options there
       (epsilon-greedy with ``epsilon_sweep``), so each tile's values are learned from targets already learned;
    3. *laps*: ``lap_steps`` steps of laps from the start, epsilon decaying from ``epsilon_start`` to
       ``epsilon_end``, so the values settle on the entry states the greedy policy meets.

    Attributes:
        n_cars: cars driving at once.
        explore_steps, min_entries, steps_per_tile, window, lap_steps: the phases above.
        alpha: the floor of the step size of the completion update (``alpha_n = max(alpha, 1 / n)``).
        epsilon_sweep: option exploration in the sweep; epsilon_start, epsilon_end: in the laps.
        start_share: share of the explore phase's restarts at the SPEC start state (the others at recorded entries).
        buffer: entry states recorded per tile.
        option_step_limit: an option still running after this many steps is cut off and fails.
        lap_step_limit: a car driving longer than this since its restart restarts (its last option fails).
        failure_cost: cost recorded for a failed option.
        seed: seed of the stage's ``torch.Generator``.
    """

    n_cars: int = 8192
    explore_steps: int = 600
    min_entries: int = 64
    steps_per_tile: int = 6
    window: int = 2
    lap_steps: int = 100
    alpha: float = 0.1
    epsilon_sweep: float = 1.0
    epsilon_start: float = 0.2
    epsilon_end: float = 0.0
    start_share: float = 0.2
    buffer: int = 256
    option_step_limit: int = 100
    lap_step_limit: int = 2000
    failure_cost: float = 1000.0
    seed: int = 0

    def __post_init__(self):
        check_settings(self, ("n_cars", "min_entries", "window", "buffer", "option_step_limit", "lap_step_limit"))
        for key in ("explore_steps", "steps_per_tile", "lap_steps"):
            value = getattr(self, key)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise AbstractError(f"abstract.{key} must be an integer >= 0; got {value!r}")
        check_rates("abstract", self, AbstractError)
        for key in ("epsilon_sweep", "start_share"):
            if not 0 <= getattr(self, key) <= 1:
                raise AbstractError(f"abstract.{key} must be in [0, 1]; got {getattr(self, key)!r}")

    @property
    def model_settings(self) -> None:
        """Algorithm 1 runs its options on the track: it reads no stored option model."""
        return None

    def describe(self) -> dict:
        return {"name": "qlearning", **asdict(self)}

    def learn(self, track: Track, library: OptionLibrary, model=None, log=no_log) -> AbstractResult:
        run = _Run(self, track, library, log)
        k = track.n_tiles
        steps = 0
        while steps < self.explore_steps and not bool((run.buffers.written[1:] >= self.min_entries).all()):
            run.step(1.0, lambda m: run.restart_anywhere(m), truncate=None)
            steps += 1
        explored = steps
        for frontier in reversed(range(k)):
            for _ in range(self.steps_per_tile):
                run.step(self.epsilon_sweep, lambda m, f=frontier: run.restart_at(m, f, min(f + self.window, k)),
                         truncate=self.window)
        for i in range(self.lap_steps):
            epsilon = self.epsilon_start + (self.epsilon_end - self.epsilon_start) * i / max(self.lap_steps - 1, 1)
            run.step(epsilon, lambda m: run.restart_at_start(m), truncate=None)
        return AbstractResult(run.policy(), {**run.stats, "explore_steps": explored})


class _Run:
    """The cars and tables of one ``AbstractQLearning.learn``: ``step`` advances every car by one batched step."""

    def __init__(self, learner: AbstractQLearning, track: Track, library: OptionLibrary, log):
        self.learner, self.track, self.log = learner, track, log
        self.gen = torch.Generator().manual_seed(learner.seed)
        self.executor = OptionExecutor(library, TrackFrames(track))
        self.sizes = (track.n_tiles, library.partition.n_cells, library.n_goals)
        self.completion = torch.zeros(*self.sizes, dtype=torch.float32)
        self.counts = torch.zeros(self.completion.numel(), dtype=torch.float32)
        self.buffers = EntryBuffers(track.n_tiles, learner.buffer)
        n = learner.n_cars
        self.state, self.tile = start_states(track, n)
        self.buffers.record(self.state[:1], self.tile[:1], torch.zeros(1, dtype=torch.long))  # tile 0's one entry
        self.cell = torch.zeros(n, dtype=torch.long)
        self.goal = torch.zeros(n, dtype=torch.long)
        self.option_age = torch.zeros(n, dtype=torch.long)
        self.lap_age = torch.zeros(n, dtype=torch.long)
        self.options_run = torch.zeros(n, dtype=torch.long)  # options ended since the car's restart
        self.stats = {"finishes": 0, "options": 0, "failed_options": 0, "car_steps": 0, "restarts": 0}
        self.t0 = time.perf_counter()
        self._choose(torch.arange(n), *self._scores(self.state, self.tile, self.cell), 1.0)

    def _scores(self, state, tile, cell) -> tuple[torch.Tensor, torch.Tensor]:
        """``V_g(s) + C(k, c, g)`` and ``V_g(s)`` of every option for cars at ``state`` entering ``tile`` through
        ``cell``, each ``(M, G)``."""
        costs = self.executor.true_costs(state, tile)
        return costs + self.completion[tile, cell], costs

    def _choose(self, idx, scores, costs, epsilon: float) -> None:
        """Epsilon-greedy options for cars ``idx``; exploration is uniform over the options that can finish in time."""
        explore = torch.rand(len(idx), generator=self.gen) < epsilon
        noise = torch.rand(scores.shape, generator=self.gen).masked_fill_(costs >= self.learner.option_step_limit, 2.0)
        self.goal[idx] = torch.where(explore, noise.argmin(1), scores.argmin(1))
        self.option_age[idx] = 0

    # -- where restarting cars start: (state (m, 4), tile (m,), cell (m,)) --

    def restart_at_start(self, m: int):
        state, tile = start_states(self.track, m)
        return state, tile, torch.zeros(m, dtype=torch.long)

    def restart_anywhere(self, m: int):
        fresh = self.restart_at_start(m)
        recorded = self.buffers.sample(m, self.gen)
        if recorded is None:
            return fresh
        at_start = torch.rand(m, generator=self.gen) < self.learner.start_share
        return (torch.where(at_start[:, None], fresh[0], recorded[0]),
                *(torch.where(at_start, a, b) for a, b in zip(fresh[1:], recorded[1:])))

    def restart_at(self, m: int, low: int, high: int):
        recorded = self.buffers.sample(m, self.gen, low, high)
        return self.restart_at_start(m) if recorded is None else recorded

    def step(self, epsilon: float, restart, truncate: int | None) -> None:
        """One batched step of every car: act, update the completion values of the options that ended, record the
        entries, choose the next options, restart the cars that finished, failed or ran ``truncate`` options."""
        lrn, (_, n_cells, n_goals) = self.learner, self.sizes
        ex = self.executor
        out = ex.sim.step(self.state, self.tile, ex.act(self.state, self.tile, self.goal))
        self.option_age += 1
        self.lap_age += 1
        failed = ~(out.advanced | out.finished) & (
            (self.option_age >= lrn.option_step_limit) | (self.lap_age >= lrn.lap_step_limit))
        ended = (out.advanced | out.finished | failed).nonzero().flatten()
        # cars entering the next tile: their scores there give both the target and their next decision
        going = out.advanced.nonzero().flatten()
        new_cell = ex.exit_cell(out.state.index_select(0, going), self.tile.index_select(0, going))
        next_tile = out.tile
        scores, costs = self._scores(out.state.index_select(0, going), next_tile.index_select(0, going), new_cell)
        if len(ended):
            # onward values over the entries some car has updated: an unknown entry's 0 would be an optimistic
            # target (SPEC section 4); a car whose next cell has no known option teaches nothing yet
            known = self.counts.view(self.sizes)[next_tile.index_select(0, going), new_cell] > 0
            target = torch.zeros(len(self.tile), dtype=torch.float32)
            target[going] = scores.masked_fill(~known, float("inf")).amin(1)
            target = torch.where(failed, lrn.failure_cost, target).index_select(0, ended)
            informed = torch.isfinite(target)
            entry = (self.tile.index_select(0, ended) * n_cells + self.cell.index_select(0, ended)) * n_goals
            entry = entry + self.goal.index_select(0, ended)
            update_means_(self.completion.view(-1), self.counts, entry[informed], target[informed], lrn.alpha)
            self.options_run[ended] += 1
        self.state, self.tile = out.state, next_tile.clone()
        self.cell[going] = new_cell
        if len(going):
            self.buffers.record(self.state.index_select(0, going), self.tile.index_select(0, going), new_cell)
            self._choose(going, scores, costs, epsilon)
        done = out.finished | failed
        if truncate is not None:
            done |= self.options_run >= truncate
        again = done.nonzero().flatten()
        if len(again):
            state, tile, cell = restart(len(again))
            self.state = self.state.clone()
            self.state[again], self.tile[again], self.cell[again] = state, tile, cell
            self.lap_age[again] = 0
            self.options_run[again] = 0
            self._choose(again, *self._scores(state, tile, cell), epsilon)
        st = self.stats
        st["finishes"] += int(out.finished.sum())
        st["failed_options"] += int(failed.sum())
        st["options"] += len(ended)
        st["restarts"] += len(again)
        st["car_steps"] += len(self.tile)
        if st["car_steps"] // len(self.tile) % 100 == 0:
            calls = st["car_steps"] // len(self.tile)
            self.log("finishes", st["finishes"], calls)
            self.log("failed_options", st["failed_options"], calls)
            self.log("epsilon", epsilon, calls)
            self.log("car_steps_per_s", st["car_steps"] / (time.perf_counter() - self.t0), calls)

    def policy(self) -> AbstractPolicy:
        """The learned completion values, unvisited entries filled pessimistically (``base.fill_unseen``)."""
        seen = (self.counts > 0).view(self.sizes)
        for k in range(self.sizes[0]):  # a loop over tiles
            self.completion[k] = fill_unseen(self.completion[k], seen[k], self.learner.failure_cost)
        self.stats["entries_updated"] = int(seen.sum())
        self.stats["car_steps_per_s"] = self.stats["car_steps"] / max(time.perf_counter() - self.t0, 1e-9)
        return AbstractPolicy(self.completion, self.executor)
