"""Batched Q-learning with thousands of cars at once on interpolated Q-grids (the paper's learner).

Cars drive the simulator (``domain.step``), one batched step at a time, and every transition is a TD update.
Q-learning is off-policy and the dynamics do not depend on the goal, so every transition updates **all G
goals** (their targets differ only at termination). Two ways of running it share this module:

- The flat baseline (``starts="jitter"``, ``bootstrap="actions"``): cars act epsilon-greedily for their own goal
  and restart when they terminate or after ``rollout_len`` steps, near live nodes, following a backward
  curriculum over the tiles (the frontier moves from the finish to the start), then anywhere. A target reads
  the landing's least interpolated action cost, ``1 + min_a sum_c w_c Q(c, a)`` (``q_tables.ActionTables``).
- The option library (``starts="nodes"``, ``bootstrap="nodes"``): exploring starts. Sweep after sweep, a car
  starts at every allowed (node, action) pair, in value iteration's order (from the exit back); on this
  deterministic simulator one transition from a node gives its entry's exact target. A target reads the
  landing's interpolated node values, ``1 + sum_c w_c V(c)`` with ``V(c) = Q(c, a*(c))`` the node's greedy
  action: the Bellman operator ``value_iteration`` applies, so both learners have the same fixed point on
  the grid. The node values are kept beside ``Q`` and brought up to date by each update
  (``q_tables.NodeTables``), so a target reads ``C x G`` numbers instead of ``C x A x G``.

Entries ``(node, action)`` that no transition has reached yet are *unknown* (``seen``): the learner's own
interpolation reads only the known corners (weights renormalised), an entry's first update sets it to the
weighted mean of its targets, and the ``Q`` returned holds ``cap`` there (no information: the greedy policy
avoids them). So one car that gets through carries values back at once, instead of an optimistic zero that
every one of the nine actions at all four corners must first be taught out of. TD errors reach the corners
by their weights and simultaneous ones are reduced per entry (see ``q_learning``). Beside the (pseudo-)costs
``Q`` it learns ``Q_true``: the cost of the greedy policy of ``Q`` without pseudo-reward.

Glossary: ``N`` cars, ``C`` corners of a point, ``M`` grid nodes, ``A`` actions, ``G`` goals.
``q_tables.NodeTables`` are node-major, ``(M, A, G)``, so that one corner's values for all goals (and actions) are one
contiguous row.
"""

from __future__ import annotations

import math
import time

import torch

from ta_torch.checkpoint import Checkpoint
from ta_torch.domain import stall_mask
from ta_torch.learners.actions import DEFAULT_CAP
from ta_torch.learners.q_tables import ActionTables, NodeTables
from ta_torch.learners.result import Logger, LowLevelResult, no_log
from ta_torch.sim import N_ACTIONS

STARTS = ("jitter", "nodes")
BOOTSTRAPS = ("actions", "nodes")


def schedule(domain, steps_per_tile: int) -> torch.Tensor:
    """``(K + 1,)`` long: the batched step at which the curriculum's frontier reaches each tile, last tile
    first (entry ``j`` for tile ``K - 1 - j``), and last the step at which the final phase begins. Each tile
    gets ``steps_per_tile`` steps scaled by its size (``domain.tile_sizes``)."""
    sizes = domain.tile_sizes().flip(0)
    lengths = (steps_per_tile * sizes).round().long().clamp(min=1 if steps_per_tile else 0)
    return torch.cat([torch.zeros(1, dtype=torch.long), lengths.cumsum(0)])


class _Starts:
    """Where restarting cars go (see ``q_learning``): ``starts="jitter"``, a frontier tile and the tiles after it,
    then anywhere; ``starts="nodes"``, the next (node, action) pairs of a sweep."""

    def __init__(self, domain, bounds: torch.Tensor, window: int, refresh: float, start_share: float, starts: str,
                 shuffle: float):
        self.domain, self.bounds, self.window, self.refresh = domain, bounds, window, refresh
        self.start_share, self.starts, self.shuffle = start_share, starts, shuffle
        if starts == "nodes":
            blocks = domain.blocks()  # value iteration's order: the last tile first, each from its exit back
            self.node_state = torch.cat([b.state for b in blocks])
            self.node_tile = torch.cat([b.tile for b in blocks])
            self.pairs = (~stall_mask(self.node_state[:, 3])).view(-1).nonzero().squeeze(1)  # position * A + action
            self.order, self.cursor = self.pairs, len(self.pairs)  # the first call begins a sweep

    def __call__(self, n: int, step: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor,
                                                                         torch.Tensor | None]:
        """``n`` start states ``(n, 4)``, their tiles ``(n,)`` and their first actions ``(n,)`` (None: the
        behaviour policy's)."""
        if self.starts == "nodes":
            pair = self._next_pairs(n, gen)
            node = torch.div(pair, N_ACTIONS, rounding_mode="floor")
            return self.node_state[node].clone(), self.node_tile[node].clone(), pair % N_ACTIONS
        k = self.domain.n_tiles
        phase = int(torch.searchsorted(self.bounds, torch.tensor(step), right=True)) - 1
        tile = None
        if phase < k:  # curriculum: frontier tile f, starts in [f, f + window), some refreshes in [f, K)
            f = k - 1 - phase
            span = torch.full((n,), min(self.window, k - f), dtype=torch.float64)
            span[torch.rand(n, generator=gen) < self.refresh] = k - f
            tile = f + (torch.rand(n, generator=gen, dtype=torch.float64) * span).long().clamp(max=k - 1 - f)
        state, tile = self.domain.sample(n, gen, tile)
        if phase >= k and self.start_share > 0 and hasattr(self.domain, "start"):
            at_start = torch.rand(n, generator=gen) < self.start_share
            s0, t0 = self.domain.start(int(at_start.sum()))
            state[at_start], tile[at_start] = s0, t0
        return state, tile, None

    def _next_pairs(self, n: int, gen: torch.Generator) -> torch.Tensor:
        """The next ``n`` pairs of the current sweep, beginning new sweeps as they run out. A sweep holds every
        allowed (node, action) pair once, in value iteration's order moved by up to a ``shuffle`` share of the
        pairs (a local shuffle: neighbours in one batch are different nodes)."""
        out = []
        while n > 0:
            if self.cursor == len(self.order):
                p = len(self.pairs)
                key = torch.arange(p, dtype=torch.float64) + torch.rand(p, generator=gen, dtype=torch.float64) * (
                    self.shuffle * p)
                self.order, self.cursor = self.pairs[key.argsort()], 0
            take = min(n, len(self.order) - self.cursor)
            out.append(self.order[self.cursor:self.cursor + take])
            self.cursor += take
            n -= take
        return torch.cat(out) if out else self.pairs[:0]

    def tensors(self) -> dict[str, torch.Tensor]:
        """What a checkpoint must hold to continue the same sweep."""
        if self.starts != "nodes":
            return {}
        return {"sweep_order": self.order, "sweep_cursor": torch.tensor(self.cursor)}

    def load(self, t: dict[str, torch.Tensor]) -> None:
        if self.starts == "nodes":
            self.order, self.cursor = t["sweep_order"], int(t["sweep_cursor"])


def q_learning(
    domain,
    n_cars: int = 4096,
    n_steps: int = 300,
    alpha: float = 0.3,
    epsilon_start: float = 0.5,
    epsilon_end: float = 0.05,
    rollout_len: int = 15,
    steps_per_tile: int = 150,
    window: int = 2,
    refresh: float = 0.1,
    start_share: float = 0.0,
    starts: str = "jitter",
    sweeps: float = 6.0,
    shuffle: float = 0.1,
    bootstrap: str = "actions",
    true_values: bool = False,
    seed: int = 0,
    cap: float = DEFAULT_CAP,
    log: Logger = no_log,
    log_every: int = 100,
    checkpoint: Checkpoint | None = None,
) -> LowLevelResult:
    """Learn a domain's Q-grids by batched Q-learning.

    Where cars start, ``starts="jitter"`` (a backward curriculum, then the whole domain): the frontier tile
    ``f`` moves from the last tile to tile 0, ``steps_per_tile`` batched steps per tile (scaled by tile size); a
    car that restarts starts uniformly in tiles ``[f, f + window)``, or with probability ``refresh`` in
    ``[f, K)`` (the tiles already learned). Then ``n_steps`` batched steps start cars uniformly over the whole
    domain, or with probability ``start_share`` at the start state. An option domain has one tile: its
    curriculum is ``steps_per_tile`` steps in that tile. A start is near a live node: the position jittered by
    up to half a cell, heading and speed uniform on their lattices.

    ``starts="nodes"`` (exploring starts in sweeps): a car starts exactly at a live node and its first action is
    given. Starts come from sweeps: a sweep holds every allowed (node, action) pair once, in value iteration's
    order (the last tile first, each tile from its exit back), shuffled locally by up to a ``shuffle`` share of
    the sweep. The run lasts about ``sweeps`` sweeps (``sweeps * pairs * rollout_len / n_cars`` batched steps);
    ``steps_per_tile``, ``n_steps``, ``window``, ``refresh`` and ``start_share`` do not apply.

    The TD target of car ``i`` (``bootstrap``): ``y_i = 1 + min_a sum_c w_c Q(c, a)`` at its landing, the least
    interpolated action cost over the corners whose entry is known (``"actions"``), or ``y_i = 1 + sum_c w_c
    V(c)`` with ``V(c) = Q(c, a*(c))`` the node's greedy action cost, over the known nodes (``"nodes"``: value
    iteration's operator); at termination its terminal cost. A landing with nothing known yet teaches nothing.

    The update (a stable reduction of simultaneous TD errors): car ``i`` with target ``y_i`` and TD error
    ``delta_i = y_i - Q(s_i, a_i)`` reaches each corner of its state with the corner's weight ``w_i``. At every
    (goal, node, action) entry, the increments of all cars of one batched step are reduced to
    ``alpha * sum_i w_i delta_i / max(1, sum_i w_i)``: the plain update where the entry gets less than one unit
    of weight, the weight-normalised mean TD error where many cars crowd it (a sum, ``index_add_``, would
    overshoot by the number of cars and diverge). An unknown entry's first update is ``sum_i w_i y_i / sum_i
    w_i``. Targets are clamped to ``[1, cap]``, values to ``[0, cap]``: no update can leave that range, so no
    value can become infinite or NaN.

    Args:
        domain: an ``OptionDomain`` or ``TrackDomain``.
        n_cars: cars simulated at once.
        n_steps: batched steps of the final phase (each updates ``n_cars`` transitions for every goal).
        alpha: step size.
        epsilon_start, epsilon_end: exploration, decayed linearly over the whole run.
        rollout_len: steps before a car restarts at a new start state.
        steps_per_tile: batched steps of the curriculum per tile (0: no curriculum).
        window: tiles at and after the frontier where curriculum cars start.
        refresh: share of curriculum starts anywhere at or after the frontier.
        start_share: share of final-phase starts at the start state (track domains).
        starts: ``"jitter"`` or ``"nodes"`` (see above).
        sweeps: node starts: how many sweeps the run lasts.
        shuffle: node starts: how far (a share of the sweep) a pair may move from value iteration's order.
        bootstrap: ``"actions"`` or ``"nodes"`` (see above).
        true_values: also learn the true cost of each goal's greedy policy.
        seed: seed of this learner's own ``torch.Generator``.
        checkpoint: where to save the whole learning state periodically and resume from it; a resumed run
            ends with the same result as an uninterrupted one.
    """
    checkpoint = checkpoint or Checkpoint(None)
    gen = torch.Generator().manual_seed(seed)
    g = domain.n_goals
    bounds = schedule(domain, steps_per_tile)
    tables = NodeTables.empty(domain, true_values) if bootstrap == "nodes" else ActionTables(domain, true_values, cap)
    restart = _Starts(domain, bounds, window, refresh, start_share, starts, shuffle)
    if starts == "nodes":
        total = max(1, math.ceil(sweeps * len(restart.pairs) * rollout_len / n_cars))
    else:
        total = int(bounds[-1]) + n_steps

    state, tile, first_action = restart(n_cars, 0, gen)
    goal = torch.randint(0, g, (n_cars,), generator=gen)
    age = torch.zeros(n_cars, dtype=torch.long)
    t0, td_sum, first = time.perf_counter(), 0.0, 0
    saved = checkpoint.load()
    if saved is not None:
        saved_tensors, counters = saved
        tables.load(saved_tensors)
        restart.load(saved_tensors)
        state, tile, goal, age = (saved_tensors[k] for k in ("state", "tile", "goal", "age"))
        first_action = saved_tensors.get("first_action")
        gen.set_state(saved_tensors["generator"])
        first, td_sum = counters["step"], counters["td_sum"]
    for step in range(first, total):
        epsilon = epsilon_start + (epsilon_end - epsilon_start) * step / max(total - 1, 1)
        # exploring starts: a car's first action is its start pair's
        forced = None if first_action is None else torch.where(age == 0, first_action, -1)
        tr, td_abs = tables.step(domain, state, tile, goal, forced, epsilon, gen, alpha, cap)
        td_sum += td_abs
        done = tr.terminal >= 0
        age += 1
        restart_now = done | (age >= rollout_len)
        state, tile = tr.state, tr.tile
        n_new = int(restart_now.sum())
        if n_new:
            fresh_state, fresh_tile, fresh_action = restart(n_new, step + 1, gen)
            state = state.clone()
            state[restart_now], tile = fresh_state, tile.clone()
            tile[restart_now] = fresh_tile
            if fresh_action is not None:
                first_action[restart_now] = fresh_action
            goal[restart_now] = torch.randint(0, g, (n_new,), generator=gen)
            age[restart_now] = 0
        if (step + 1) % log_every == 0:
            elapsed = time.perf_counter() - t0
            log("qlearning/td_error", td_sum / log_every, step + 1)
            log("qlearning/epsilon", epsilon, step + 1)
            log("perf/updates_per_s", (step + 1 - first) * n_cars / elapsed, step + 1)
            td_sum = 0.0
        if checkpoint.due():
            extra = {} if first_action is None else {"first_action": first_action}
            checkpoint.save({**tables.tensors(), **restart.tensors(), **extra, "state": state, "tile": tile,
                             "goal": goal, "age": age, "generator": gen.get_state()},
                            {"step": step + 1, "td_sum": td_sum})
    q, v_true = tables.result(domain, cap)
    checkpoint.clear()
    return LowLevelResult(q, v_true, {"updates": total * n_cars, "resumed_at": first,
                                      "wall_s": time.perf_counter() - t0})
