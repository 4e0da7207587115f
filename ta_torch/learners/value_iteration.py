"""Synchronous fitted value iteration over the grid nodes, with the simulator as the model.

Each node's 9 successors are simulated once; the landing points' corners and weights form a sparse
matrix ``P`` (rows: node x action, columns: nodes + terminal nodes), so one sweep over a chunk of nodes is
``Q = 1 + P @ V`` for all G goals at once, then ``V = min_a Q`` (stopped cars may not stand still).

Blocks come from the domain in dependency order (on a track, the last tile first: cars only move forward),
and within a block chunks are swept in order with their new values used at once (Gauss-Seidel between
chunks, synchronous within one). Beside the policy's own (pseudo-)costs the sweep carries the true cost of
the greedy policy, ``V_true = 1 + P[a*] V_true`` with terminal cost 0 (SPEC section 4's second value).
"""

from __future__ import annotations

import time

import torch

from ta_torch.domain import ACTIONS, stall_mask
from ta_torch.learners.base import DEFAULT_CAP, LowLevelResult, Logger, no_log
from ta_torch.sim import N_ACTIONS


def _transition_matrix(domain, state, tile, n_columns: int) -> torch.Tensor:
    """CSR ``(n * A, n_columns)`` float32 of the landing weights of every node-action pair."""
    n = state.shape[0]
    tr = domain.step(state.repeat_interleave(N_ACTIONS, 0), tile.repeat_interleave(N_ACTIONS, 0), ACTIONS.repeat(n))
    c = tr.corners.index.shape[1]
    crow = torch.arange(0, n * N_ACTIONS * c + 1, c, dtype=torch.int64)
    return torch.sparse_csr_tensor(crow, tr.corners.index.reshape(-1), tr.corners.weight.reshape(-1).float(),
                                   size=(n * N_ACTIONS, n_columns))


def _backup(p: torch.Tensor, values: torch.Tensor, stalled: torch.Tensor, n_goals: int, cap: float):
    """One Bellman backup of a chunk: returns ``(q (n, A, G), v (n, W))``; W = G or 2G with true values."""
    qq = (p @ values).add_(1.0).view(-1, N_ACTIONS, values.shape[1])
    q = qq[..., :n_goals].masked_fill(stalled[:, :, None], float("inf"))
    best = q.argmin(1)  # (n, G)
    v = q.gather(1, best[:, None]).squeeze(1)
    if values.shape[1] > n_goals:
        v_true = qq[..., n_goals:].gather(1, best[:, None]).squeeze(1)
        v = torch.cat([v, v_true], 1)
    return q, v.clamp_(max=cap)


def value_iteration(
    domain,
    max_sweeps: int = 300,
    tol: float = 1e-3,
    chunk_nodes: int = 16384,
    cap: float = DEFAULT_CAP,
    true_values: bool = False,
    log: Logger = no_log,
) -> LowLevelResult:
    """Solve a domain by value iteration.

    Args:
        domain: an ``OptionDomain`` or ``TrackDomain``.
        max_sweeps: sweeps per block at most.
        tol: stop a block when no value moved more than this (steps) in a sweep.
        chunk_nodes: nodes per sparse matrix (bounds memory: ``chunk_nodes * 9 * W`` floats).
        cap: value of nodes that reach no terminal.
        true_values: also compute each goal's greedy true cost (for options).
        log: ``log(tag, value, step)`` for learning curves.
    """
    g, m, t = domain.n_goals, domain.n_nodes, domain.n_terminal
    width = 2 * g if true_values else g
    values = torch.full((m + t, width), cap, dtype=torch.float32)
    values[m:, :g] = domain.terminal_cost
    values[m:, g:] = 0.0
    q_table = torch.full((g, m, N_ACTIONS), cap, dtype=torch.float32)
    sweeps_total, t0 = 0, time.perf_counter()
    for b, block in enumerate(domain.blocks()):
        chunks = []
        for start in range(0, len(block.nodes), chunk_nodes):
            sl = slice(start, start + chunk_nodes)
            p = _transition_matrix(domain, block.state[sl], block.tile[sl], m + t)
            chunks.append((block.nodes[sl], p, stall_mask(block.state[sl, 3])))
        values[block.nodes] = 0.0
        for sweep in range(max_sweeps):
            delta = 0.0
            for nodes, p, stalled in chunks:
                _, v = _backup(p, values, stalled, g, cap)
                moved = (v - values[nodes]).abs()
                delta = max(delta, float(moved[v < cap].max()) if (v < cap).any() else 0.0)
                values[nodes] = v
            sweeps_total += 1
            log("vi/max_delta", delta, sweeps_total)
            if delta < tol:
                break
        for nodes, p, stalled in chunks:
            q, _ = _backup(p, values, stalled, g, cap)
            q_table[:, nodes] = q.clamp(max=cap).permute(2, 0, 1)
    log("vi/sweeps", sweeps_total, sweeps_total)
    v_true = values[:m, g:].t().contiguous() if true_values else None
    return LowLevelResult(q_table, v_true, {"sweeps": sweeps_total, "wall_s": time.perf_counter() - t0})
