"""Epsilon-greedy Q-learning with thousands of cars at once on interpolated Q-grids (the paper's learner).

Cars act epsilon-greedily for their own goal through the simulator (``domain.step``) and restart when they
terminate or after ``rollout_len`` steps. Where they restart follows a backward curriculum over the tiles
(the frontier moves from the finish to the start, so that values are learned where the tiles ahead already
have them), then the whole domain (see ``q_learning``). Q-learning is off-policy and the dynamics do not
depend on the goal, so every transition updates **all G goals** (their targets differ only at termination).

Entries ``(node, action)`` that no transition has reached yet are *unknown*: they hold ``cap`` (no
information: the greedy policy avoids them, exploration reaches them), the learner's own interpolation reads
only the known corners (weights renormalised) and an entry's first update sets it to the weighted mean of its
targets. So one car that gets through carries values back at once, instead of an optimistic zero that every
one of the nine actions at all four corners must first be taught out of. TD errors reach the corners by
their weights and simultaneous ones are reduced per entry (see ``q_learning``). Beside the (pseudo-)costs
``Q`` it learns ``Q_true``: the cost of the greedy policy of ``Q`` without pseudo-reward.
"""

from __future__ import annotations

import time

import torch

from ta_torch.checkpoint import Checkpoint
from ta_torch.domain import stall_mask
from ta_torch.grid import Corners, entry_sums
from ta_torch.learners.base import ACTION_PREFERENCE, DEFAULT_CAP, Logger, LowLevelResult, no_log, node_stall_mask
from ta_torch.sim import N_ACTIONS


def _explore(costs: torch.Tensor, speed: torch.Tensor, epsilon: float, generator: torch.Generator) -> torch.Tensor:
    """Epsilon-greedy over the allowed actions: ``costs (N, A)`` -> ``(N,)``."""
    banned = stall_mask(speed)
    best = (costs.masked_fill(banned, float("inf")) - ACTION_PREFERENCE).argmin(1)
    noise = torch.rand(costs.shape, generator=generator).masked_fill(banned, -1.0)
    explore = torch.rand(costs.shape[0], generator=generator) < epsilon
    return torch.where(explore, noise.argmax(1), best)


def schedule(domain, steps_per_tile: int) -> torch.Tensor:
    """``(K + 1,)`` long: the batched step at which the curriculum's frontier reaches each tile, last tile
    first (entry ``j`` for tile ``K - 1 - j``), and last the step at which the final phase begins. Each tile
    gets ``steps_per_tile`` steps scaled by its size (``domain.tile_sizes``)."""
    sizes = domain.tile_sizes().flip(0)
    lengths = (steps_per_tile * sizes).round().long().clamp(min=1 if steps_per_tile else 0)
    return torch.cat([torch.zeros(1, dtype=torch.long), lengths.cumsum(0)])


def _restart(domain, n: int, step: int, bounds: torch.Tensor, window: int, refresh: float, start_share: float,
             gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Fresh start states for ``n`` cars at batched step ``step`` (see ``q_learning``)."""
    k = domain.n_tiles
    phase = int(torch.searchsorted(bounds, torch.tensor(step), right=True)) - 1
    if phase < k:  # curriculum: frontier tile f, starts in [f, f + window), some refreshes in [f, K)
        f = k - 1 - phase
        span = torch.full((n,), min(window, k - f), dtype=torch.float64)
        span[torch.rand(n, generator=gen) < refresh] = k - f
        tile = f + (torch.rand(n, generator=gen, dtype=torch.float64) * span).long().clamp(max=k - 1 - f)
        return domain.sample(n, gen, tile)
    state, tile = domain.sample(n, gen)
    if start_share > 0 and hasattr(domain, "start"):
        at_start = torch.rand(n, generator=gen) < start_share
        s0, t0 = domain.start(int(at_start.sum()))
        state[at_start], tile[at_start] = s0, t0
    return state, tile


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
    true_values: bool = False,
    seed: int = 0,
    cap: float = DEFAULT_CAP,
    log: Logger = no_log,
    log_every: int = 100,
    checkpoint: Checkpoint | None = None,
) -> LowLevelResult:
    """Learn a domain's Q-grids by batched Q-learning.

    Where cars start (a backward curriculum, then the whole domain): the frontier tile ``f`` moves from the
    last tile to tile 0, ``steps_per_tile`` batched steps per tile (scaled by tile size); a car that restarts
    starts uniformly in tiles ``[f, f + window)``, or with probability ``refresh`` in ``[f, K)`` (the tiles
    already learned). Then ``n_steps`` batched steps start cars uniformly over the whole domain, or with
    probability ``start_share`` at the start state. An option domain has one tile: its curriculum is
    ``steps_per_tile`` steps of uniform starts.

    The update (a stable reduction of simultaneous TD errors): car ``i`` with target ``y_i`` (1 plus the
    least known cost of its landing, or its terminal cost) and TD error ``delta_i = y_i - Q(s_i, a_i)`` reaches
    each corner of its state with the corner's weight ``w_i``. At every (goal, node, action) entry, the
    increments of all cars of one batched step are reduced to ``alpha * sum_i w_i delta_i / max(1, sum_i w_i)``:
    the plain update where the entry gets less than one unit of weight, the weight-normalised mean TD error
    where many cars crowd it (a sum, ``index_add_``, would overshoot by the number of cars and diverge). An
    unknown entry's first update is ``sum_i w_i y_i / sum_i w_i``. A car whose landing has no known action
    yet teaches nothing (weight 0). Targets are clamped to ``[1, cap]``, values to ``[0, cap]``: no
    update can leave that range, so no value can become infinite or NaN.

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
        true_values: also learn the true cost of each goal's greedy policy.
        seed: seed of this learner's own ``torch.Generator``.
        checkpoint: where to save the whole learning state periodically and resume from it; a resumed run
            ends with the same result as an uninterrupted one.
    """
    checkpoint = checkpoint or Checkpoint(None)
    gen = torch.Generator().manual_seed(seed)
    g, m = domain.n_goals, domain.n_nodes
    bounds = schedule(domain, steps_per_tile)
    total = int(bounds[-1]) + n_steps
    q = torch.full((g, m, N_ACTIONS), cap, dtype=torch.float32)
    q_true = torch.full_like(q, cap) if true_values else None
    seen = torch.zeros(m * N_ACTIONS, dtype=torch.bool)  # (node, action) entries that have had an update
    terminal_cost = domain.terminal_cost.t().contiguous()  # (G, T)

    def restart(n: int, step: int):
        return _restart(domain, n, step, bounds, window, refresh, start_share, gen)

    state, tile = restart(n_cars, 0)
    goal = torch.randint(0, g, (n_cars,), generator=gen)
    age = torch.zeros(n_cars, dtype=torch.long)
    cars = torch.arange(n_cars)
    t0, td_sum, first = time.perf_counter(), 0.0, 0
    saved = checkpoint.load()
    if saved is not None:
        tensors, counters = saved
        q, seen, state, tile, goal, age = (tensors[k] for k in ("q", "seen", "state", "tile", "goal", "age"))
        q_true = tensors.get("q_true")
        gen.set_state(tensors["generator"])
        first, td_sum = counters["step"], counters["td_sum"]
    flat_q = q.view(g, -1)
    flat_true = q_true.view(g, -1) if q_true is not None else None
    for step in range(first, total):
        epsilon = epsilon_start + (epsilon_end - epsilon_start) * step / max(total - 1, 1)
        corners = domain.locate(state, tile)
        costs = _read(q, seen, corners, cap)  # (G, N, A)
        action = _explore(costs[goal, cars], state[:, 3], epsilon, gen)
        tr = domain.step(state, tile, action)
        done = tr.terminal >= 0
        safe = Corners(tr.corners.index.clamp(max=m - 1), tr.corners.weight)
        next_costs = _read(q, seen, safe, cap)  # (G, N, A)
        banned = stall_mask(tr.state[:, 3])[None]
        next_best = next_costs.masked_fill(banned, float("inf")).amin(-1)  # (G, N)
        end_cost = terminal_cost[:, tr.terminal.clamp(min=0)]  # (G, N)
        informed = done | (next_best < cap).any(0)  # a landing with no updated action yet teaches nothing
        target = 1.0 + torch.where(done[None], end_cost, next_best).clamp(0.0, cap - 1.0)
        now = costs[:, cars, action]
        per_car = [target - now, target]  # TD errors and targets, (G, N) each
        if q_true is not None:
            chosen = (next_costs.masked_fill(banned, float("inf")) - ACTION_PREFERENCE).argmin(-1, keepdim=True)
            next_true = _read(q_true, seen, safe, cap).gather(-1, chosen).squeeze(-1)
            target_true = 1.0 + torch.where(done[None], torch.zeros_like(next_true), next_true).clamp(0.0, cap - 1.0)
            per_car += [target_true - _read(q_true, seen, corners, cap)[:, cars, action], target_true]
        n_corners = corners.index.shape[1]
        values = torch.stack(per_car)[..., None].expand(-1, -1, -1, n_corners).reshape(len(per_car), g, -1)
        entry, total_w, sums = entry_sums((corners.index * N_ACTIONS + action[:, None]).reshape(-1),
                                          (corners.weight * informed[:, None]).reshape(-1).float(), values)
        old = seen[entry]
        for table, (td, tgt) in zip([t for t in (flat_q, flat_true) if t is not None], sums.split(2)):
            # the reduction of the docstring, per (goal, node, action) entry
            value = torch.where(old, table[:, entry] + alpha * td / total_w.clamp(min=1.0), tgt / total_w)
            table[:, entry] = value.clamp(0.0, cap)
        seen[entry] = True
        delta = (target - now)[:, informed]
        td_sum += float(delta.abs().mean()) if delta.numel() else 0.0
        age += 1
        restart_now = done | (age >= rollout_len)
        state, tile = tr.state, tr.tile
        n_new = int(restart_now.sum())
        if n_new:
            fresh_state, fresh_tile = restart(n_new, step + 1)
            state = state.clone()
            state[restart_now], tile = fresh_state, tile.clone()
            tile[restart_now] = fresh_tile
            goal[restart_now] = torch.randint(0, g, (n_new,), generator=gen)
            age[restart_now] = 0
        if (step + 1) % log_every == 0:
            elapsed = time.perf_counter() - t0
            log("qlearning/td_error", td_sum / log_every, step + 1)
            log("qlearning/epsilon", epsilon, step + 1)
            log("perf/updates_per_s", (step + 1 - first) * n_cars / elapsed, step + 1)
            td_sum = 0.0
        if checkpoint.due():
            tensors = {"q": q, "seen": seen, "state": state, "tile": tile, "goal": goal, "age": age,
                       "generator": gen.get_state()}
            if q_true is not None:
                tensors["q_true"] = q_true
            checkpoint.save(tensors, {"step": step + 1, "td_sum": td_sum})
    v_true = None
    if q_true is not None:
        best = (q.masked_fill(node_stall_mask(domain), float("inf")) - ACTION_PREFERENCE).argmin(-1, keepdim=True)
        v_true = q_true.gather(-1, best).squeeze(-1)
    checkpoint.clear()
    return LowLevelResult(q, v_true, {"updates": total * n_cars, "resumed_at": first,
                                      "wall_s": time.perf_counter() - t0})


KNOWN_WEIGHT = 1e-6  # a point is known when its known corners carry more than this share of its weight


def _read(table: torch.Tensor, seen: torch.Tensor, corners: Corners, cap: float) -> torch.Tensor:
    """Interpolated action costs ``(G, N, A)`` over the corners whose (node, action) entry has been updated,
    their weights renormalised; ``cap`` where no corner has been."""
    g, m, a = table.shape
    n, c = corners.index.shape
    values = table.index_select(1, corners.index.reshape(-1)).view(g, n, c, a)
    known = seen.view(m, a).index_select(0, corners.index.reshape(-1)).view(n, c, a)
    w = corners.weight.to(table.dtype)[:, :, None] * known  # (N, C, A)
    total = w.sum(1)  # (N, A)
    # known corners that carry (almost) no weight do not make a point known: renormalising them would read the
    # value of a far corner (and a floor on the divisor would read a scaled-down one, near zero)
    known_point = total > KNOWN_WEIGHT
    out = (values * w[None]).sum(2) / torch.where(known_point, total, 1.0)[None]
    return torch.where(known_point[None], out, torch.full_like(out, cap))
