"""Epsilon-greedy Q-learning with thousands of cars at once on interpolated Q-grids (the paper's learner).

Cars start uniformly over the state space (the paper's "uniform sampling"), act epsilon-greedily for their
own goal and restart when they terminate or after ``rollout_len`` steps. Q-learning is off-policy and the
dynamics do not depend on the goal, so every transition updates **all G goals** (their targets differ
only at termination). TD errors are spread to the corners by their weights with ``index_add_`` (a sum over
the cars that share a node). Beside the (pseudo-)costs ``Q`` it learns ``Q_true``: the cost of the greedy
policy of ``Q`` without pseudo-reward.
"""

from __future__ import annotations

import time

import torch

from ta_torch.checkpoint import Checkpoint
from ta_torch.domain import stall_mask
from ta_torch.grid import Corners, interpolate, spread_
from ta_torch.learners.base import ACTION_PREFERENCE, DEFAULT_CAP, Logger, LowLevelResult, no_log
from ta_torch.sim import N_ACTIONS


def _explore(costs: torch.Tensor, speed: torch.Tensor, epsilon: float, generator: torch.Generator) -> torch.Tensor:
    """Epsilon-greedy over the allowed actions: ``costs (N, A)`` -> ``(N,)``."""
    banned = stall_mask(speed)
    best = (costs.masked_fill(banned, float("inf")) - ACTION_PREFERENCE).argmin(1)
    noise = torch.rand(costs.shape, generator=generator).masked_fill(banned, -1.0)
    explore = torch.rand(costs.shape[0], generator=generator) < epsilon
    return torch.where(explore, noise.argmax(1), best)


def q_learning(
    domain,
    n_cars: int = 4096,
    n_steps: int = 2000,
    alpha: float = 0.3,
    epsilon_start: float = 0.5,
    epsilon_end: float = 0.05,
    rollout_len: int = 60,
    true_values: bool = False,
    seed: int = 0,
    cap: float = DEFAULT_CAP,
    log: Logger = no_log,
    log_every: int = 100,
    checkpoint: Checkpoint | None = None,
) -> LowLevelResult:
    """Learn a domain's Q-grids by batched Q-learning.

    Args:
        domain: an ``OptionDomain`` or ``TrackDomain``.
        n_cars: cars simulated at once.
        n_steps: batched steps (each updates ``n_cars`` transitions for every goal).
        alpha: step size of each car's TD error at a node (scaled by the corner weight).
        epsilon_start, epsilon_end: exploration, decayed linearly over the run.
        rollout_len: steps before a car restarts at a new uniform state.
        true_values: also learn the true cost of each goal's greedy policy.
        seed: seed of this learner's own ``torch.Generator``.
        checkpoint: where to save the whole learning state periodically and resume from it; a resumed run
            ends with the same result as an uninterrupted one.
    """
    checkpoint = checkpoint or Checkpoint(None)
    gen = torch.Generator().manual_seed(seed)
    g, m = domain.n_goals, domain.n_nodes
    q = torch.zeros(g, m, N_ACTIONS, dtype=torch.float32)
    q_true = torch.zeros_like(q) if true_values else None
    terminal_cost = domain.terminal_cost.t().contiguous()  # (G, T)
    state, tile = domain.sample(n_cars, gen)
    goal = torch.randint(0, g, (n_cars,), generator=gen)
    age = torch.zeros(n_cars, dtype=torch.long)
    cars = torch.arange(n_cars)
    t0, td_sum, first = time.perf_counter(), 0.0, 0
    saved = checkpoint.load()
    if saved is not None:
        tensors, counters = saved
        q, state, tile, goal, age = (tensors[k] for k in ("q", "state", "tile", "goal", "age"))
        q_true = tensors.get("q_true")
        gen.set_state(tensors["generator"])
        first, td_sum = counters["step"], counters["td_sum"]
    for step in range(first, n_steps):
        epsilon = epsilon_start + (epsilon_end - epsilon_start) * step / max(n_steps - 1, 1)
        corners = domain.locate(state, tile)
        costs = interpolate(q, corners)  # (G, N, A)
        action = _explore(costs[goal, cars], state[:, 3], epsilon, gen)
        tr = domain.step(state, tile, action)
        done = tr.terminal >= 0
        safe = Corners(tr.corners.index.clamp(max=m - 1), tr.corners.weight)
        next_costs = interpolate(q, safe)  # (G, N, A)
        banned = stall_mask(tr.state[:, 3])[None]
        next_best = next_costs.masked_fill(banned, float("inf")).amin(-1)
        end_cost = terminal_cost[:, tr.terminal.clamp(min=0)]  # (G, N)
        target = 1.0 + torch.where(done[None], end_cost, next_best).clamp(max=cap)
        delta = target - costs[:, cars, action]
        spread_(q, corners, alpha * delta, action=action)
        if q_true is not None:
            chosen = (next_costs.masked_fill(banned, float("inf")) - ACTION_PREFERENCE).argmin(-1, keepdim=True)
            next_true = interpolate(q_true, safe).gather(-1, chosen).squeeze(-1)
            target_true = 1.0 + torch.where(done[None], torch.zeros_like(next_true), next_true).clamp(max=cap)
            now_true = interpolate(q_true, corners)[:, cars, action]
            spread_(q_true, corners, alpha * (target_true - now_true), action=action)
        td_sum += float(delta.abs().mean())
        age += 1
        restart = done | (age >= rollout_len)
        state, tile = tr.state, tr.tile
        n_new = int(restart.sum())
        if n_new:
            fresh_state, fresh_tile = domain.sample(n_new, gen)
            state = state.clone()
            state[restart], tile = fresh_state, tile.clone()
            tile[restart] = fresh_tile
            goal[restart] = torch.randint(0, g, (n_new,), generator=gen)
            age[restart] = 0
        if (step + 1) % log_every == 0:
            elapsed = time.perf_counter() - t0
            log("qlearning/td_error", td_sum / log_every, step + 1)
            log("qlearning/epsilon", epsilon, step + 1)
            log("perf/updates_per_s", (step + 1 - first) * n_cars / elapsed, step + 1)
            td_sum = 0.0
        if checkpoint.due():
            tensors = {"q": q, "state": state, "tile": tile, "goal": goal, "age": age,
                       "generator": gen.get_state()}
            if q_true is not None:
                tensors["q_true"] = q_true
            checkpoint.save(tensors, {"step": step + 1, "td_sum": td_sum})
    v_true = None
    if q_true is not None:
        best = (q.masked_fill(_node_stall(domain, m), float("inf")) - ACTION_PREFERENCE).argmin(-1, keepdim=True)
        v_true = q_true.gather(-1, best).squeeze(-1)
    checkpoint.clear()
    return LowLevelResult(q, v_true, {"updates": n_steps * n_cars, "resumed_at": first,
                                      "wall_s": time.perf_counter() - t0})


def _node_stall(domain, m: int) -> torch.Tensor:
    """``(1, M, A)`` stall mask at the nodes (zero-speed nodes may not keep speed zero)."""
    speed = torch.zeros(m, dtype=torch.float64)
    for block in domain.blocks():
        speed[block.nodes] = block.state[:, 3]
    return stall_mask(speed)[None]
