"""Synchronous fitted value iteration over the grid nodes, with the simulator as the model.

**Successor rows.** An action changes a car's heading and speed, then the car moves: the landing point of node
``(p, h, v)`` (position ``p``, heading ``h``, speed ``v``) under action ``(i, j)`` is the landing point of the node
``(p, h', v')`` moved one step with neither changed (action ``KEEP``), where ``h' = h + i - 1`` and
``v' = clamp(v + j - 1)``. So one sparse row per node (its landing corners and weights, its terminal, or the node it
crashes back onto) gives the value of every successor state, ``U = P @ V``, and every node's action costs are
``Q(n, a) = 1 + U[row(n, a)]`` (``successor_rows``). That is 9 times fewer products than one row per node and action,
and the same numbers: the rows of that larger matrix are these rows, repeated.

**The minimum over the 9 actions** is taken in two steps of three: over the speed change for every successor state
(two tables: one for the straight-on heading, one for the turns, whose near-tie preferences differ), then over the
heading change for every node. Every candidate is the same float32 number as in a minimum over all 9 actions
(``(1 + U) - preference``), ties go to the first action in action order, and so the values are bit for bit those of
``torch.min`` over the 9 action costs of each node.

**Order.** Blocks come from the domain in dependency order (on a track, the last tile first: cars only move
forward). Within a block, chunks of ``chunk_nodes`` nodes are swept from the exit backwards and their new values
used at once (Gauss-Seidel between chunks, synchronous within one); a chunk is processed a few positions at a time so
that its working set stays in the cache. With ``alternate`` every other sweep goes the other way, from the entry:
a car heading away from the exit lands farther from it, so its chain of values runs against the exit-first order.
That pays on the SPEC grid's option sets (17 sweeps against 22 on the 5x5x4 turn), where every move leaves its cell,
and costs on coarse grids, where forward chains need many exit-first sweeps (flat m1 at ``dx=0.125``: 416 against
231): it is off by default.

**Stops.** A car that stops or crashes stays where it is: the successor row of a stopped node is the node itself,
and a crash row reads the stopped node of the same position and heading exactly (weight one). Slow manoeuvres (turn
around by stopping, turning and starting again, or by crashing into a wall and turning) are chains of such
same-position steps, and in a synchronous update each link costs a whole sweep (the 16 sweeps of a U-turn). With
``stops_first`` each position first backs up its stopped nodes (``vi_sweep.optimize_stopped``: the same numbers
``vi_sweep.optimize`` gives them), writes them into the rows that read them (the stopped rows and the crash rows,
``vi_sweep.STOP_PASSES`` times, so that a crash-and-turn chain advances that many links), and only then backs up
every node. Values still fall (or rise) monotonically: each update is a backup of current values, only fresher. The
5x5x4 option sets need 19 and 22 sweeps instead of 47 and 50 (``python -m ta_torch.bench --only vi`` times both orders).

Beside the policy's own (pseudo-)costs the sweep carries the true cost of the greedy policy,
``V_true = 1 + P[a*] V_true`` with terminal cost 0 (SPEC section 4's second value).

**Fixed actions.** ``fixed`` gives some positions an action per node and goal instead of the minimum (the airports
library's far field follows its coarse options there, ``option_learning.learn_library``): their values are the cost of that
action, ``1 + U[row(n, a)]``, for the policy's costs and the true costs alike.
"""

from __future__ import annotations

import time

import torch

from ta_torch.checkpoint import Checkpoint
from ta_torch.learners.actions import DEFAULT_CAP
from ta_torch.learners.result import Logger, LowLevelResult, no_log
from ta_torch.learners.vi_sweep import BANNED, Chunk, FixedActions, Moves, Rows, Speeds, successor_rows, sweep_chunk
from ta_torch.sim import N_ACTIONS
from ta_torch.threads import single_threaded_ops

CHUNK_FLOATS = 1 << 18  # values per chunk at most with ``stops_first`` (1 MiB: 7 positions of 100 goals)
KEEP = 4  # keep heading and speed: the action that moves a successor state
GROUP_FLOATS = 1 << 15  # floats per (positions, headings, speeds, columns) slab processed at once (128 KiB)
EXPAND_NODES = 1 << 18  # nodes per chunk when the Q-grid is formed from successor values (about 100 MiB of int64 rows)


def step_rows(domain, state: torch.Tensor, tile: torch.Tensor) -> Rows:
    """The successor rows of states ``(n, 4)``: where each lands moved one step with ``KEEP``."""
    tr = domain.step(state, tile, torch.full((state.shape[0],), KEEP, dtype=torch.long))
    return Rows(tr.corners.index, tr.corners.weight.float())


def grid_shape(domain) -> tuple[int, int]:
    """``(headings, speeds)`` of a domain's grids (the innermost node dimensions)."""
    size = domain.spacing.tile_grid(False).size
    return size[2], size[3]


class _GoalFree:
    """A domain's single-goal version without pseudo-costs (every terminal costs 0)."""

    def __init__(self, domain):
        self.domain = domain
        self.spacing = domain.spacing
        self.n_goals, self.n_nodes, self.n_terminal = 1, domain.n_nodes, domain.n_terminal
        self.terminal_cost = torch.zeros(domain.n_terminal, 1)

    def blocks(self):
        return self.domain.blocks()

    def step(self, *args):
        return self.domain.step(*args)


def goal_free_values(domain, max_sweeps: int = 300, tol: float = 1e-3, chunk_nodes: int = 16384,
                     cap: float = DEFAULT_CAP, patience: int = 15, stops_first: bool = True,
                     alternate: bool = False) -> torch.Tensor:
    """``(M,)``: the least number of steps to any terminal from every node (the goal-free option's values)."""
    free = value_iteration(_GoalFree(domain), max_sweeps, tol, chunk_nodes, cap, False, patience,
                           stops_first=stops_first, alternate=alternate)
    return free.q.amin(-1)[0]  # the least action cost (not the preference-shifted value) of every node


def value_iteration(domain, *args, **kwargs) -> LowLevelResult:
    """Solve a domain by value iteration (``_value_iteration``), with torch ops on one thread
    (``threads.single_threaded_ops``: its slabs are small)."""
    with single_threaded_ops():
        return _value_iteration(domain, *args, **kwargs)


def _value_iteration(
    domain,
    max_sweeps: int = 300,
    tol: float = 1e-3,
    chunk_nodes: int = 16384,
    cap: float = DEFAULT_CAP,
    true_values: bool = False,
    patience: int = 15,
    log: Logger = no_log,
    checkpoint: Checkpoint | None = None,
    fixed: FixedActions | None = None,
    warm: torch.Tensor | None = None,
    stops_first: bool = True,
    alternate: bool = False,
) -> LowLevelResult:
    """Solve a domain by value iteration.

    Values start from a lower bound (the least value of the block solved before, or the least terminal cost)
    and rise monotonically to the fixed point; options (``G > 1``) start from an upper bound instead (the goal-free
    cost plus the largest pseudo-cost) and fall. A node that can never reach a terminal (say, a stopped car just off
    the track, which crashes back to a stop each step) rises by exactly one step per sweep forever; when the number
    of nodes rising that fast has not changed for ``patience`` sweeps, they are set to ``cap`` at once (so that their
    neighbours stop leaning on them) and the sweeps go on until every value has settled.

    Args:
        domain: an ``OptionDomain`` or ``TrackDomain``.
        max_sweeps: sweeps per block at most.
        tol: a block has settled when no other value moved more than this (steps) in a sweep.
        chunk_nodes: nodes per Gauss-Seidel chunk.
        cap: value of nodes that reach no terminal.
        true_values: also compute each goal's greedy true cost (for options).
        patience: sweeps the set of ever-rising nodes must stay unchanged before they are capped.
        log: ``log(tag, value, step)`` for learning curves.
        checkpoint: where to save values and counters between sweeps and resume from (same result).
        fixed: positions whose nodes follow given actions (see ``FixedActions``).
        warm: ``(M,)`` the goal-free values, when the caller has them (options start from them).
        stops_first: Gauss-Seidel within each position as well (see the module docstring, "Stops"); chunks are
            then whole positions of at most ``CHUNK_FLOATS`` values (``chunk_nodes`` rounded down, at least one
            position): more frequent Gauss-Seidel updates for wide tables, few calls for narrow ones.
        alternate: sweep the chunks of a block from the exit backwards on even sweeps and the other way on odd ones.
        With both off, the sweeps are those of format 2's reference, bit for bit (``tests/reference_vi.py``).
    Returns:
        ``LowLevelResult`` with ``successor (M, G)``, the successor-state values ``U`` (``q`` is built from them
        when it is read), and ``v_true``.
    """
    g, m, t = domain.n_goals, domain.n_nodes, domain.n_terminal
    n_h, n_s = grid_shape(domain)
    hs = n_h * n_s
    speeds = Speeds(n_s)
    top = 0.0
    if g > 1:
        # Start from above: terminating the fastest way and paying the largest pseudo-cost bounds every goal's
        # cost, V_free + max pseudo >= T(V_free + max pseudo), so values fall monotonically to the fixed point in
        # about as many sweeps as the paths are long, whatever the size of the pseudo-costs.
        if warm is None:
            warm = goal_free_values(domain, max_sweeps, tol, chunk_nodes, cap, patience, stops_first, alternate)
        top = float(domain.terminal_cost.max())
    else:
        warm = None
    width = 2 * g if true_values else g
    values = torch.full((m + t + 1, width), cap, dtype=torch.float32)
    values[m:m + t, :g] = domain.terminal_cost
    values[m:m + t, g:] = 0.0
    values[m + t] = BANNED
    lower = torch.cat([domain.terminal_cost.amin(0), torch.zeros(width - g)]) if true_values else \
        domain.terminal_cost.amin(0)
    successor = torch.full((m, g), cap, dtype=torch.float32)
    sweeps_total, block_sweeps, capped_total, t0 = 0, [], 0, time.perf_counter()
    checkpoint = checkpoint or Checkpoint(None)
    blocks = domain.blocks()
    first_block, first_sweep, rising_before, stable = 0, 0, -1, 0
    resumed_at = 0  # sweeps already done when this process started (0: not resumed)
    saved = checkpoint.load()
    if saved is not None:
        tensors, counters = saved
        values, lower = tensors["values"], tensors["lower"]
        if "successor" in tensors:
            successor = tensors["successor"]
        first_block, first_sweep = counters["block"], counters["sweep"]
        rising_before, stable = counters["rising_before"], counters["stable"]
        sweeps_total, block_sweeps, capped_total = counters["sweeps"], counters["block_sweeps"], counters["capped"]
        resumed_at = sweeps_total

    def save(block: int, sweep: int) -> None:
        tensors = {"values": values, "lower": lower}
        if len(blocks) > 1:  # a single block fills its successor values only at the end
            tensors["successor"] = successor
        checkpoint.save(tensors, {"block": block, "sweep": sweep, "rising_before": rising_before, "stable": stable,
                                  "sweeps": sweeps_total, "block_sweeps": block_sweeps, "capped": capped_total})

    group = max(1, GROUP_FLOATS // (hs * width))  # positions per slab
    if stops_first:  # whole positions, and about CHUNK_FLOATS values a chunk: wide tables sweep in smaller chunks
        chunk_nodes = max(hs, min(chunk_nodes, CHUNK_FLOATS // width) // hs * hs)
    for b, block in enumerate(blocks):
        if b < first_block:
            continue
        rows = step_rows(domain, block.state, block.tile)  # row i: node block.nodes[i] as a successor state
        where = torch.full((m,), -1, dtype=torch.long)
        where[block.nodes] = torch.arange(len(block.nodes))
        mirrored = _mirrored(domain, block)
        chunks = [Chunk(block.nodes[s:s + chunk_nodes], rows, where, hs, m + t + 1, group, fixed, mirrored, n_h, n_s,
                         true_values) for s in range(0, len(block.nodes), chunk_nodes)]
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
            moves = Moves(tol, g)
            for chunk in (chunks[::-1] if alternate and sweep % 2 else chunks):
                sweep_chunk(chunk, values, g, (n_h, n_s), speeds, true_values, cap, moves, stops_first)
            delta, delta_policy, rising = moves.delta, moves.delta_policy, moves.rising
            sweeps_total += 1
            log("vi/max_delta", delta, sweeps_total)
            log("vi/max_delta_policy", delta_policy, sweeps_total)
            if delta < tol and rising == 0:
                break
            stable = stable + 1 if rising == rising_before else 0
            rising_before = rising
            if stable >= patience:  # the same nodes keep rising by a step a sweep: no terminal is reachable
                for nodes, up in moves.ups:
                    up = up > 0.5
                    capped_total += int(up.any(1).sum())
                    values[nodes] = values[nodes].masked_fill(up, cap)
                stable, rising_before = 0, -1
            if checkpoint.due():
                save(b, sweep + 1)
        # successor values consistent with the final (capped) values
        successor[block.nodes] = rows.csr(m + t + 1) @ values[:, :g]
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
    live, mirror = torch.zeros(m, dtype=torch.bool), torch.zeros(m, dtype=torch.bool)
    for block in blocks:
        live[block.nodes] = True
        mirror[block.nodes] = _mirrored(domain, block)
    return LowLevelResult(None, v_true, stats, successor=successor, expand=_Expander(live, mirror, n_h, n_s, cap))


def _mirrored(domain, block) -> bool:
    """Whether a block's nodes live in a mirrored frame (a right turn's tile of a track)."""
    frames = getattr(domain, "frames", None)
    return frames is not None and bool(frames.mirror(block.tile[:1])[0] < 0)


class _Expander:
    """Builds ``q (G, M, A)`` from successor values: ``min(1 + U[row(n, a)], cap)``, ``cap`` at nodes no block holds and
    for the actions a stopped car may not take (what value iteration's action costs always held there)."""

    def __init__(self, live: torch.Tensor, mirror: torch.Tensor, n_h: int, n_s: int, cap: float):
        self.live, self.mirror, self.n_h, self.n_s, self.cap = live, mirror, n_h, n_s, cap

    def __call__(self, successor: torch.Tensor) -> torch.Tensor:
        """``successor (M, G)`` -> ``q (G, M, A)``, formed ``EXPAND_NODES`` nodes at a time (a loop over chunks of
        nodes: the int64 successor rows of a whole long track would take several times its Q-grid)."""
        m, g = successor.shape
        mirror = self.mirror if bool(self.mirror.any()) else None
        ext = torch.cat([successor, torch.full((1, g), BANNED)])
        q = torch.empty((g, m, N_ACTIONS), dtype=ext.dtype)
        for start in range(0, m, EXPAND_NODES):
            nodes = torch.arange(start, min(start + EXPAND_NODES, m))
            rows = successor_rows(nodes, self.n_h, self.n_s, banned=m, mirror=None if mirror is None else mirror[nodes])
            part = ext.index_select(0, rows.reshape(-1)).add_(1.0).view(len(nodes), N_ACTIONS, g).clamp_(max=self.cap)
            part[~self.live[nodes]] = self.cap
            q[:, start:start + len(nodes)] = part.permute(2, 0, 1)
        return q
