"""Value iteration's sweep machinery (``value_iteration``'s docstring tells the method): the successor rows of a
domain's nodes (``successor_rows``, ``Rows``), nodes that follow given actions (``FixedActions``), and one
Gauss-Seidel chunk's backups (``Chunk``, ``sweep_chunk``): the minimum over the 9 actions in two steps of three
(``optimize``), the stopped nodes first (``optimize_stopped``), and how far a sweep moved the values (``Moves``).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import torch

from ta_torch.learners.actions import ACTION_PREFERENCE
from ta_torch.sim import N_ACTIONS

BANNED = 1.0e9  # the value of the row that excluded actions read
STOP_PASSES = 2  # passes over a position's stopped nodes per sweep (``sweep_chunk``)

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


class Speeds:
    """The successor speed of each node speed under the three speed changes."""

    def __init__(self, n_speeds: int):
        s = torch.arange(n_speeds)
        self.maps = [(s - 1).clamp(min=0), s, (s + 1).clamp(max=n_speeds - 1)]

    def candidates(self, u: torch.Tensor) -> list[torch.Tensor]:
        """``u (P, H, S, W)`` at the successor speed of each node speed, for each speed change ``j``."""
        return [u.index_select(2, self.maps[0]), u, u.index_select(2, self.maps[2])]  # j = 1 keeps the speed


def optimize(u: torch.Tensor, g: int, speeds: Speeds, true_values: bool, mirrored: bool = False,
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


def optimize_stopped(u1: torch.Tensor, g: int, true_values: bool, mirrored: bool = False) -> torch.Tensor:
    """Backups of the stopped nodes (speed 0) of ``P`` positions from the successor values at speed 1,
    ``u1 (P, H, W)`` (the rows a stopped car reads: it must speed up): ``(P, H, W)``, the same numbers ``optimize``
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
    """Positions whose nodes take a given action per goal instead of the minimum (``value_iteration``, "Fixed actions").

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


class Chunk:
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


class Moves:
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


def sweep_chunk(chunk: Chunk, values: torch.Tensor, g: int, hs: tuple[int, int], speeds: Speeds,
                 true_values: bool, cap: float, moves: Moves, stops_first: bool) -> None:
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
                torch.clamp(optimize_stopped(u4[:, :, 1], g, true_values, chunk.mirrored), max=cap, out=u4[:, :, 0])
                if len(gr.crash_rows):
                    u.index_copy_(0, gr.crash_rows, u4[:, :, 0].reshape(-1, width).index_select(0, gr.crash_src))
        v = new[at:at + rows] if direct else torch.empty(rows, width)
        if gr.follow is None or gr.follow_mask is not None:
            optimize(u.view(gr.n_pos, n_h, n_s, width), g, speeds, true_values, chunk.mirrored,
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
