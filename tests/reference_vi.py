"""The value iteration of format 2 libraries (one sparse row per node and action), kept as the reference that
``ta_torch.learners.value_iteration`` reproduces bit for bit (``tests/test_learners.py``).

Synchronous fitted value iteration over the grid nodes, with the simulator as the model.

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
import warnings

import torch

from ta_torch.checkpoint import Checkpoint
from ta_torch.domain import ACTIONS, stall_mask
from ta_torch.learners.actions import ACTION_PREFERENCE, DEFAULT_CAP
from ta_torch.learners.result import Logger, LowLevelResult, no_log
from ta_torch.sim import N_ACTIONS

BANNED = 1.0e9  # the value of the column that excluded actions land on


def _transition_matrix(domain, state, tile, banned_column: int) -> torch.Tensor:
    """CSR ``(n * A, banned_column + 1)`` float32 of the landing weights of every node-action pair.

    Excluded pairs (a stopped car that stays stopped) land on ``banned_column``, whose value no action
    can beat, so a sweep needs no mask.
    """
    n = state.shape[0]
    tr = domain.step(state.repeat_interleave(N_ACTIONS, 0), tile.repeat_interleave(N_ACTIONS, 0), ACTIONS.repeat(n))
    index, weight = tr.corners.index.clone(), tr.corners.weight.float()
    banned = stall_mask(state[:, 3]).reshape(-1)
    index[banned] = banned_column
    weight[banned] = torch.tensor([1.0] + [0.0] * (weight.shape[1] - 1))
    c = index.shape[1]
    crow = torch.arange(0, n * N_ACTIONS * c + 1, c, dtype=torch.int64)
    with warnings.catch_warnings():  # "sparse CSR support is in beta": the CPU matmul used here is stable
        warnings.simplefilter("ignore", UserWarning)
        return torch.sparse_csr_tensor(crow, index.reshape(-1), weight.reshape(-1),
                                       size=(n * N_ACTIONS, banned_column + 1), check_invariants=False)


def _backup(p: torch.Tensor, values: torch.Tensor, n_goals: int, cap: float):
    """One Bellman backup of a chunk: returns ``(q (n, A, G), v (n, W))``; W = G or 2G with true values."""
    qq = (p @ values).add_(1.0).view(-1, N_ACTIONS, values.shape[1])
    q = qq[..., :n_goals]
    # the action greedy execution takes; min(dim) returns values and indices in one fast pass (argmin over
    # a middle dimension is several times slower on CPU)
    shifted, best = (q - ACTION_PREFERENCE[None, :, None]).min(1)  # (n, G)
    v = shifted + ACTION_PREFERENCE[best]
    if values.shape[1] > n_goals:
        v = torch.cat([v, qq[..., n_goals:].gather(1, best[:, None]).squeeze(1)], 1)
    return q, v.clamp_(max=cap)


class _GoalFree:
    """A domain's single-goal version without pseudo-costs (every terminal costs 0)."""

    def __init__(self, domain):
        self.domain = domain
        self.n_goals, self.n_nodes, self.n_terminal = 1, domain.n_nodes, domain.n_terminal
        self.terminal_cost = torch.zeros(domain.n_terminal, 1)

    def blocks(self):
        return self.domain.blocks()

    def step(self, *args):
        return self.domain.step(*args)


def value_iteration(
    domain,
    max_sweeps: int = 300,
    tol: float = 1e-3,
    chunk_nodes: int = 16384,
    cap: float = DEFAULT_CAP,
    true_values: bool = False,
    patience: int = 15,
    log: Logger = no_log,
    checkpoint: Checkpoint | None = None,
) -> LowLevelResult:
    """Solve a domain by value iteration.

    Values start from a lower bound (the least value of the block solved before, or the least terminal cost)
    and rise monotonically to the fixed point. A node that can never reach a terminal (say, a stopped car
    just off the track, which crashes back to a stop each step) rises by exactly one step per sweep forever;
    when the number of nodes rising that fast has not changed for ``patience`` sweeps, they are set to
    ``cap`` at once (so that their neighbours stop leaning on them) and the sweeps go on until every value
    has settled.

    Args:
        domain: an ``OptionDomain`` or ``TrackDomain``.
        max_sweeps: sweeps per block at most.
        tol: a block has settled when no other value moved more than this (steps) in a sweep.
        chunk_nodes: nodes per sparse matrix (bounds memory: ``chunk_nodes * 9 * W`` floats).
        cap: value of nodes that reach no terminal.
        true_values: also compute each goal's greedy true cost (for options).
        patience: sweeps the set of ever-rising nodes must stay unchanged before they are capped.
        checkpoint: where to save values and counters between sweeps and resume from (same result).
        log: ``log(tag, value, step)`` for learning curves.
    """
    g, m, t = domain.n_goals, domain.n_nodes, domain.n_terminal
    warm = None
    if g > 1:
        # Start from above: terminating the fastest way and paying the largest pseudo-cost bounds every goal's
        # cost, V_free + max pseudo >= T(V_free + max pseudo), so values fall monotonically to the fixed
        # point in about as many sweeps as the paths are long, whatever the size of the pseudo-costs.
        free = value_iteration(_GoalFree(domain), max_sweeps, tol, chunk_nodes, cap, False, patience)
        warm = free.q.amin(-1)[0]  # (M,)
        top = float(domain.terminal_cost.max())
    width = 2 * g if true_values else g
    values = torch.full((m + t + 1, width), cap, dtype=torch.float32)
    values[m:m + t, :g] = domain.terminal_cost
    values[m:m + t, g:] = 0.0
    values[m + t] = BANNED
    q_table = torch.full((g, m, N_ACTIONS), cap, dtype=torch.float32)
    lower = torch.cat([domain.terminal_cost.amin(0), torch.zeros(width - g)]) if true_values else \
        domain.terminal_cost.amin(0)
    sweeps_total, block_sweeps, capped_total, t0 = 0, [], 0, time.perf_counter()
    checkpoint = checkpoint or Checkpoint(None)
    blocks = domain.blocks()
    first_block, first_sweep, rising_before, stable = 0, 0, -1, 0
    resumed_at = 0  # sweeps already done when this process started (0: not resumed)
    saved = checkpoint.load()
    if saved is not None:
        tensors, counters = saved
        values, lower = tensors["values"], tensors["lower"]
        q_table = tensors.get("q_table", q_table)
        first_block, first_sweep = counters["block"], counters["sweep"]
        rising_before, stable = counters["rising_before"], counters["stable"]
        sweeps_total, block_sweeps, capped_total = counters["sweeps"], counters["block_sweeps"], counters["capped"]
        resumed_at = sweeps_total

    def save(block: int, sweep: int) -> None:
        tensors = {"values": values, "lower": lower}
        if len(blocks) > 1:  # a single block fills its action costs only at the end
            tensors["q_table"] = q_table
        checkpoint.save(tensors, {"block": block, "sweep": sweep, "rising_before": rising_before, "stable": stable,
                                  "sweeps": sweeps_total, "block_sweeps": block_sweeps, "capped": capped_total})

    for b, block in enumerate(blocks):
        if b < first_block:
            continue
        chunks = []
        for start in range(0, len(block.nodes), chunk_nodes):
            sl = slice(start, start + chunk_nodes)
            chunks.append((block.nodes[sl], _transition_matrix(domain, block.state[sl], block.tile[sl], m + t)))
        resuming = b == first_block and first_sweep > 0
        if not resuming:
            rising_before, stable = -1, 0
            if warm is None:
                values[block.nodes] = lower
            else:
                values[block.nodes, :g] = (warm[block.nodes, None] + top).clamp(max=cap)
                values[block.nodes, g:] = warm[block.nodes, None]
        sweep = first_sweep - 1 if resuming else -1
        for sweep in range(first_sweep if resuming else 0, max_sweeps):
            delta, rising, delta_policy, ups = 0.0, 0, 0.0, []
            for nodes, p in chunks:
                _, v = _backup(p, values, g, cap)
                moved = v - values[nodes]
                up = moved >= 1.0 - tol
                ups.append(up)
                rising += int(up.any(1).sum())
                delta = max(delta, float(moved.abs().masked_fill(up, 0.0).max()))
                delta_policy = max(delta_policy, float(moved[:, :g].abs().masked_fill(up[:, :g], 0.0).max()))
                values[nodes] = v
            sweeps_total += 1
            log("vi/max_delta", delta, sweeps_total)
            log("vi/max_delta_policy", delta_policy, sweeps_total)
            if delta < tol and rising == 0:
                break
            stable = stable + 1 if rising == rising_before else 0
            rising_before = rising
            if stable >= patience:  # the same nodes keep rising by a step a sweep: no terminal is reachable
                for (nodes, _), up in zip(chunks, ups):
                    capped_total += int(up.any(1).sum())
                    values[nodes] = values[nodes].masked_fill(up, cap)
                stable, rising_before = 0, -1
            if checkpoint.due():
                save(b, sweep + 1)
        for nodes, p in chunks:  # action costs consistent with the final (capped) values
            q, _ = _backup(p, values, g, cap)
            q_table[:, nodes] = q.clamp(max=cap).permute(2, 0, 1)
        block_sweeps.append(sweep + 1)
        lower = values[block.nodes].amin(0)
        if checkpoint.due() and b + 1 < len(blocks):
            save(b + 1, 0)
    checkpoint.clear()
    log("vi/sweeps", sweeps_total, sweeps_total)
    v_true = values[:m, g:].t().contiguous() if true_values else None
    stats = {"sweeps": sweeps_total, "max_block_sweeps": max(block_sweeps), "capped_nodes": capped_total,
             "resumed_at": resumed_at,
             "wall_s": time.perf_counter() - t0}
    return LowLevelResult(q_table, v_true, stats)
