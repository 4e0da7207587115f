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
``stops_first`` each position first backs up its stopped nodes (``_stopped``: the same numbers ``_optimize`` gives
them), writes them into the rows that read them (the stopped rows and the crash rows, ``STOP_PASSES`` times, so
that a crash-and-turn chain advances that many links), and only then backs up every node. Values still fall (or
rise) monotonically: each update is a backup of current values, only fresher. The 5x5x4 option sets need 19 and 22
sweeps instead of 47 and 50 (``python -m ta_torch.bench --only vi`` times both orders).

Beside the policy's own (pseudo-)costs the sweep carries the true cost of the greedy policy,
``V_true = 1 + P[a*] V_true`` with terminal cost 0 (SPEC section 4's second value).

**Fixed actions.** ``fixed`` gives some positions an action per node and goal instead of the minimum (the airports
library's far field follows its coarse options there, ``options.learn_library``): their values are the cost of that
action, ``1 + U[row(n, a)]``, for the policy's costs and the true costs alike.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import torch

from ta_torch.checkpoint import Checkpoint
from ta_torch.learners.actions import ACTION_PREFERENCE, DEFAULT_CAP
from ta_torch.learners.result import Logger, LowLevelResult, no_log
from ta_torch.sim import N_ACTIONS
from ta_torch.threads import single_threaded_ops

BANNED = 1.0e9  # the value of the row that excluded actions read
CHUNK_FLOATS = 1 << 18  # values per chunk at most with ``stops_first`` (1 MiB: 7 positions of 100 goals)
STOP_PASSES = 2  # passes over a position's stopped nodes per sweep (``_sweep_chunk``)
KEEP = 4  # keep heading and speed: the action that moves a successor state
GROUP_FLOATS = 1 << 15  # floats per (positions, headings, speeds, columns) slab processed at once (128 KiB)

# The near-tie preference of action 3 i + j: the turns (i = 0, 2) share one set, straight on (i = 1) has its own.
_SIDE = ACTION_PREFERENCE[0:3]
_MID = ACTION_PREFERENCE[3:6]
assert torch.equal(ACTION_PREFERENCE[6:9], _SIDE), "the preference must not depend on the turn's direction"
# per speed change j, (2, 1, 1, 1, 1): the preference of a turn and of straight on, for both tables at once
_PREFS = [torch.stack([_SIDE[j], _MID[j]]).view(2, 1, 1, 1, 1) for j in range(3)]
_ONE = torch.tensor(1.0)


def successor_rows(node: torch.Tensor, n_headings: int, n_speeds: int, banned: int = -1,
                   mirror: torch.Tensor | None = None) -> torch.Tensor:
    """``(n, 9)``: the successor-state row ``row(n, a)`` of each node and action, in the nodes' own numbering.

    Nodes are numbered position-major with heading then speed innermost (``grid.UniformGrid``), so the successor
    state of node ``(p, h, v)`` under action ``3 i + j`` is node ``(p, h + i - 1 (mod H), clamp(v + j - 1))``; in a
    mirrored frame (``mirror (n,)`` True: a right turn's tile on a track) the heading changes the other way. The
    actions a stopped car may not take (``domain.stall_mask``) read ``banned``.
    """
    hs = n_headings * n_speeds
    v = node % n_speeds
    h = torch.div(node % hs, n_speeds, rounding_mode="floor")
    base = node - node % hs
    actions = torch.arange(N_ACTIONS)
    di, dj = torch.div(actions, 3, rounding_mode="floor") - 1, actions % 3 - 1
    di = di[None, :] if mirror is None else torch.where(mirror[:, None], -di[None, :], di[None, :])
    h2 = torch.remainder(h[:, None] + di, n_headings)
    v2 = (v[:, None] + dj[None, :]).clamp(0, n_speeds - 1)
    rows = base[:, None] + h2 * n_speeds + v2
    return torch.where((v[:, None] == 0) & (dj[None, :] <= 0), banned, rows)


@dataclass(frozen=True)
class Rows:
    """Sparse successor rows in fixed-width form: row ``r`` reads ``index[r, c]`` with ``weight[r, c]``."""

    index: torch.Tensor  # (n, C) long columns (nodes, then terminals)
    weight: torch.Tensor  # (n, C) float32

    def csr(self, ncols: int) -> torch.Tensor:
        n, c = self.index.shape
        crow = torch.arange(0, n * c + 1, c, dtype=torch.int64)
        with warnings.catch_warnings():  # "sparse CSR support is in beta": the CPU matmul used here is stable
            warnings.simplefilter("ignore", UserWarning)
            return torch.sparse_csr_tensor(crow, self.index.reshape(-1), self.weight.reshape(-1), size=(n, ncols),
                                           check_invariants=False)

    def take(self, rows: torch.Tensor) -> Rows:
        return Rows(self.index.index_select(0, rows), self.weight.index_select(0, rows))


def step_rows(domain, state: torch.Tensor, tile: torch.Tensor) -> Rows:
    """The successor rows of states ``(n, 4)``: where each lands moved one step with ``KEEP``."""
    tr = domain.step(state, tile, torch.full((state.shape[0],), KEEP, dtype=torch.long))
    return Rows(tr.corners.index, tr.corners.weight.float())


def grid_shape(domain) -> tuple[int, int]:
    """``(headings, speeds)`` of a domain's grids (the innermost node dimensions)."""
    size = domain.spacing.tile_grid(False).size
    return size[2], size[3]


def _first_min(c0: torch.Tensor, c1: torch.Tensor, c2: torch.Tensor):
    """Elementwise minimum of three candidates, and ``(n0, n1)`` (float 0 or 1): 1 where ``c0`` (``c1``) is above the
    minimum. The first candidate that reaches the minimum is ``c0`` where ``n0 = 0``, else ``c1`` where ``n1 = 0``,
    else ``c2`` (``_select``).

    Float arithmetic only: comparisons and ``where`` on CPU run many times slower than ``minimum`` and ``sign``, and
    ``sign(c - low)`` is 1 exactly where ``c`` is above the minimum, 0 where it reaches it.
    """
    low = torch.minimum(c0, c1)
    torch.minimum(low, c2, out=low)
    return low, torch.sub(c0, low).sign_(), torch.sub(c1, low).sign_()


def _select(n, x0, x1, x2, out: torch.Tensor | None = None) -> torch.Tensor:
    """The candidate ``_first_min`` chose: ``lerp`` with a weight of exactly 0 or 1 gives one end exactly (torch's
    ``lerp`` computes ``end - (end - start) * (1 - w)`` for ``w >= 0.5``)."""
    inner = torch.lerp(x1, x2, n[1])
    return torch.lerp(x0, inner, n[0], out=out) if out is not None else torch.lerp(x0, inner, n[0])


def _turns(x: torch.Tensor, mirrored: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """``x (P, H, ...)`` at the heading a right turn (i = 0) and a left turn (i = 2) lead to, for every node heading
    (in a mirrored frame a right turn raises the local heading): two views of one periodically padded copy."""
    padded = torch.cat([x[:, -1:], x, x[:, :1]], 1)
    down, up = padded[:, :-2], padded[:, 2:]  # at heading h - 1, and at h + 1
    return (up, down) if mirrored else (down, up)


class _Speeds:
    """The successor speed of each node speed under the three speed changes."""

    def __init__(self, n_speeds: int):
        s = torch.arange(n_speeds)
        self.maps = [(s - 1).clamp(min=0), s, (s + 1).clamp(max=n_speeds - 1)]

    def candidates(self, u: torch.Tensor) -> list[torch.Tensor]:
        """``u (P, H, S, W)`` at the successor speed of each node speed, for each speed change ``j``."""
        return [u.index_select(2, self.maps[0]), u, u.index_select(2, self.maps[2])]  # j = 1 keeps the speed


def _optimize(u: torch.Tensor, g: int, speeds: _Speeds, true_values: bool, mirrored: bool = False,
              out: torch.Tensor | None = None) -> torch.Tensor:
    """Backups of every node at ``P`` positions from their successor values ``u (P, H, S, W)``: ``(P, H, S, W)``
    (into ``out`` if given).

    The policy's cost is ``min_a (1 + u[row(a)]) - pref[a]`` plus the preference of the chosen action (the first in
    action order among exact ties, as ``torch.min``); the true cost is ``1 + u_true[row(a*)]``.
    """
    q = speeds.candidates(u[..., :g] + _ONE)  # the cost of each speed change j, for every successor heading
    # (q[1] is a fresh tensor, q[0] and q[2] copies: writing into them is safe)
    # a stopped car may not stay stopped (domain.stall_mask): at speed 0 it must speed up (j = 2)
    q[0][:, :, 0] = BANNED
    q[1][:, :, 0] = BANNED
    # both tables at once, (2, P, H, S, G): the turns' preferences (i = 0, 2) and straight on's (i = 1)
    low, *n1 = _first_min(*(q[j] - _PREFS[j] for j in range(3)))
    p = _select(n1, *_pref_planes(low.shape))
    side, mid, side_p, mid_p = low[0], low[1], p[0], p[1]
    # the heading change i: 0 turns right, 1 keeps the heading, 2 turns left
    right, left = _turns(side, mirrored)
    low, *n2 = _first_min(right, mid, left)
    if out is None:
        out = torch.empty(*u.shape[:-1], 2 * g if true_values else g)
    torch.add(low, _select(n2, *_ordered(side_p, mid_p, mirrored)), out=out[..., :g])
    if true_values:
        tv = _select(n1, *speeds.candidates(u[..., g:]))  # (2, P, H, S, G): the true cost at each table's choice
        _select(n2, *_ordered(tv[0], tv[1], mirrored), out=out[..., g:]).add_(_ONE)
    return out


def _stopped(u1: torch.Tensor, g: int, true_values: bool, mirrored: bool = False) -> torch.Tensor:
    """Backups of the stopped nodes (speed 0) of ``P`` positions from the successor values at speed 1,
    ``u1 (P, H, W)`` (the rows a stopped car reads: it must speed up): ``(P, H, W)``, the same numbers ``_optimize``
    gives those nodes (the same float operations on the candidates a stopped car has)."""
    q = u1[..., :g] + _ONE
    side_pref, mid_pref = _SIDE[2], _MID[2]
    right, left = _turns(q - side_pref, mirrored)
    low, *n2 = _first_min(right, q - mid_pref, left)
    out = torch.empty(*u1.shape[:-1], 2 * g if true_values else g)
    torch.add(low, _select(n2, side_pref, mid_pref, side_pref), out=out[..., :g])
    if true_values:
        _select(n2, *_ordered(u1[..., g:], u1[..., g:], mirrored), out=out[..., g:]).add_(_ONE)
    return out


_PLANES: dict[tuple[int, ...], tuple[torch.Tensor, ...]] = {}


def _pref_planes(shape: tuple[int, ...]) -> tuple[torch.Tensor, ...]:
    """The three speed changes' preferences of both tables, as full tensors of ``shape`` (``lerp`` reads them fast)."""
    planes = _PLANES.get(tuple(shape))
    if planes is None:
        planes = tuple(p.expand(shape).contiguous() for p in _PREFS)
        if len(_PLANES) > 8:
            _PLANES.clear()
        _PLANES[tuple(shape)] = planes
    return planes


def _ordered(side: torch.Tensor, mid: torch.Tensor, mirrored: bool) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The three heading changes' tables in action order: right turn, straight on, left turn."""
    right, left = _turns(side, mirrored)
    return right, mid, left


class _Follow:
    """Nodes that take a given action per goal: where each node's cost is read, for the policy's and true costs."""

    def __init__(self, action: torch.Tensor, n_h: int, n_s: int, mirrored: bool, true_values: bool):
        """``action (R, G)`` long of the ``R = P * H * S`` nodes of a group (position-major)."""
        r = action.shape[0]
        local = successor_rows(torch.arange(r), n_h, n_s, banned=0, mirror=torch.full((r,), mirrored))  # (R, 9)
        rows = local.gather(1, action)  # (R, G): the successor row of each node's action for each goal
        self.index = torch.cat([rows, rows], 1) if true_values else rows

    def __call__(self, u: torch.Tensor) -> torch.Tensor:
        """``u (R, W)`` -> ``(R, W)``: ``1 + u[row(n, a(n, g)), g]``."""
        return u.gather(0, self.index).add_(1.0)


@dataclass
class FixedActions:
    """Positions whose nodes take a given action per goal instead of the minimum (see the module docstring).

    Attributes:
        positions: ``(M // (H * S),)`` bool, True at the positions whose nodes follow ``action``.
        action: ``(M, G)`` uint8 action of every node and goal (read at those positions only).
    """

    positions: torch.Tensor
    action: torch.Tensor


class _Group:
    """A few positions of a chunk: which of their nodes the chunk updates, and what fixed actions they take."""

    def __init__(self, pos: torch.Tensor, hs: int, members: torch.Tensor, fixed: FixedActions | None, n_h: int,
                 n_s: int, mirrored: bool, true_values: bool):
        self.n_pos = len(pos)
        nodes = (pos[:, None] * hs + torch.arange(hs)[None, :]).reshape(-1)
        self.rows = nodes
        keep = members[nodes]
        self.take = None if bool(keep.all()) else keep.nonzero().flatten()  # the chunk's nodes among them
        self.nodes = nodes if self.take is None else nodes[self.take]
        first, last = int(self.nodes[0]), int(self.nodes[-1])
        contiguous = last - first + 1 == len(self.nodes) and bool((self.nodes.diff() == 1).all())
        self.span = (first, last + 1) if contiguous else None  # the nodes as one slice of the value table
        self.follow, self.follow_mask = None, None
        if fixed is not None:
            follow = fixed.positions[pos]
            if bool(follow.any()):
                self.follow = _Follow(fixed.action.index_select(0, nodes).long(), n_h, n_s, mirrored, true_values)
                self.follow_mask = None if bool(follow.all()) else follow.repeat_interleave(hs).float()[:, None]

    def set_crashes(self, index: torch.Tensor, weight: torch.Tensor, n_s: int) -> None:
        """Find the group's rows that crash, from its rows' columns ``index (R, C)`` and weights: a crashed car
        keeps its position and heading at speed 0, so the row reads exactly the stopped node of the same position and
        heading. ``crash_rows`` numbers them in the group, ``crash_src`` their stopped node among the group's
        ``P * H`` stopped nodes."""
        rows = self.rows
        stopped = rows - rows % n_s
        hit = ((index == stopped[:, None]) & (weight == 1.0)).any(1) & (rows % n_s > 0)
        self.crash_rows = hit.nonzero().flatten()
        self.crash_src = torch.div(self.crash_rows, n_s, rounding_mode="floor")


class _Chunk:
    """The nodes of one Gauss-Seidel chunk, in groups of a few positions, and the successor rows of its positions
    (one sparse product a sweep gives them all; each group then reads its own slab of it)."""

    def __init__(self, nodes: torch.Tensor, rows: Rows, where: torch.Tensor, hs: int, ncols: int, group: int,
                 fixed: FixedActions | None, mirrored: bool, n_h: int, n_s: int, true_values: bool):
        self.nodes, self.mirrored = nodes, mirrored
        pos = torch.unique_consecutive(torch.div(nodes, hs, rounding_mode="floor"))
        members = torch.zeros(len(where), dtype=torch.bool)
        members[nodes] = True
        self.groups = [_Group(pos[s:s + group], hs, members, fixed, n_h, n_s, mirrored, true_values)
                       for s in range(0, len(pos), group)]
        taken = rows.take(where[torch.cat([gr.rows for gr in self.groups])])
        self.csr = taken.csr(ncols)
        at = 0
        for gr in self.groups:  # which rows of each group crash (a crash stops the car where it is)
            n = len(gr.rows)
            gr.set_crashes(taken.index[at:at + n], taken.weight[at:at + n], n_s)
            at += n
        self.order = torch.cat([gr.nodes for gr in self.groups])  # the chunk's nodes in group order


class _Moves:
    """How far a sweep moved the values: the largest move of values that did not rise by a whole step, and the nodes
    that did (``moved >= 1 - tol``: they can reach no terminal, see ``value_iteration``)."""

    def __init__(self, tol: float, g: int):
        self.threshold = torch.tensor(1.0 - tol, dtype=torch.float32)  # compared in float32, as a tensor >= float
        self.g = g
        self.delta, self.delta_policy, self.rising = 0.0, 0.0, 0
        self.ups: list[tuple[torch.Tensor, torch.Tensor]] = []  # (nodes, rising entries) of the chunks with any

    def add_chunk(self, nodes: torch.Tensor, extremes: torch.Tensor, new: torch.Tensor, old) -> None:
        """A chunk's moves: ``extremes (k, 4)`` the least and largest move of every group, of all values and of the
        policy's; ``new`` its new values and ``old()`` its old ones (read only when some value rose a whole step)."""
        low, high = extremes.amin(0), extremes.amax(0)
        if float(high[1]) < float(self.threshold):  # the common case: nothing rose a whole step
            self.delta = max(self.delta, float(high[1]), -float(low[0]))
            self.delta_policy = max(self.delta_policy, float(high[3]), -float(low[2]))
            return
        moved = new - old()
        # 1 where moved >= threshold (the sign of a float32 difference is exact), else 0: float ops only
        up = torch.sub(moved, self.threshold).sign_().add_(1.0).clamp_(max=1.0)
        self.rising += int(up.amax(1).sum())
        size = moved.abs_().mul_(up.neg().add_(1.0))  # rising entries count as 0
        self.delta = max(self.delta, float(size.amax()))
        self.delta_policy = max(self.delta_policy, float(size[:, :self.g].amax()))
        self.ups.append((nodes, up))


def _sweep_chunk(chunk: _Chunk, values: torch.Tensor, g: int, hs: tuple[int, int], speeds: _Speeds,
                 true_values: bool, cap: float, moves: _Moves, stops_first: bool) -> None:
    """Back up a chunk's nodes from the current ``values`` (synchronous within the chunk), then write them."""
    n_h, n_s = hs
    width = values.shape[1]
    new = torch.empty(len(chunk.order), width)
    extremes = torch.empty(len(chunk.groups), 4)  # per group: min and max move, of all values and of the policy's
    successor = chunk.csr @ values  # (rows of the chunk's positions, W)
    at, row = 0, 0
    for k, gr in enumerate(chunk.groups):
        rows = gr.n_pos * n_h * n_s
        u = successor[row:row + rows]
        row += rows
        direct = gr.follow is None and gr.take is None
        if direct and stops_first:
            # Gauss-Seidel within the position: a car that stops stays where it is (the successor row of a stopped
            # node is the node itself), so the moving nodes that stop read the stopped nodes' new values
            u4 = u.view(gr.n_pos, n_h, n_s, width)
            for _ in range(STOP_PASSES):
                torch.clamp(_stopped(u4[:, :, 1], g, true_values, chunk.mirrored), max=cap, out=u4[:, :, 0])
                if len(gr.crash_rows):
                    u.index_copy_(0, gr.crash_rows, u4[:, :, 0].reshape(-1, width).index_select(0, gr.crash_src))
        v = new[at:at + rows] if direct else torch.empty(rows, width)
        if gr.follow is None or gr.follow_mask is not None:
            _optimize(u.view(gr.n_pos, n_h, n_s, width), g, speeds, true_values, chunk.mirrored,
                      out=v.view(gr.n_pos, n_h, n_s, width))
        if gr.follow is not None:
            fixed = gr.follow(u)
            v = fixed if gr.follow_mask is None else fixed.mul_(gr.follow_mask).addcmul_(v, 1.0 - gr.follow_mask)
        if gr.take is not None:
            v = v.index_select(0, gr.take)
        n = len(gr.nodes)
        target = new[at:at + n]
        torch.clamp(v, max=cap, out=target)
        old = values[gr.span[0]:gr.span[1]] if gr.span is not None else values.index_select(0, gr.nodes)
        moved = target - old
        torch.aminmax(moved, out=(extremes[k, 0], extremes[k, 1]))
        torch.aminmax(moved[:, :g], out=(extremes[k, 2], extremes[k, 3]))
        at += n
    moves.add_chunk(chunk.order, extremes, new, lambda: values.index_select(0, chunk.order))
    values.index_copy_(0, chunk.order, new)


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
    speeds = _Speeds(n_s)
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
        chunks = [_Chunk(block.nodes[s:s + chunk_nodes], rows, where, hs, m + t + 1, group, fixed, mirrored, n_h, n_s,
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
            moves = _Moves(tol, g)
            for chunk in (chunks[::-1] if alternate and sweep % 2 else chunks):
                _sweep_chunk(chunk, values, g, (n_h, n_s), speeds, true_values, cap, moves, stops_first)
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
        m, g = successor.shape
        rows = successor_rows(torch.arange(m), self.n_h, self.n_s, banned=m,
                              mirror=self.mirror if bool(self.mirror.any()) else None)
        ext = torch.cat([successor, torch.full((1, g), BANNED)])
        q = (ext.index_select(0, rows.reshape(-1)).add_(1.0)).view(m, N_ACTIONS, g).clamp_(max=self.cap)
        q[~self.live] = self.cap
        return q.permute(2, 0, 1).contiguous()
