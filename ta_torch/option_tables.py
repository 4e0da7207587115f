"""What greedy execution reads of an option set: its tables, loaded on first use, and its three policy forms.

**What an option set holds.** A node's action costs are ``Q(n, a) = min(1 + U[row(n, a)], cap)``: the values ``U``
of its 9 successor states (``learners.value_iteration``), so value iteration's options store ``U`` (``G`` values a
node) instead of ``Q`` (``9 G``), and greedy execution reads the 9 successor values of each of a car's 4 corners:
the same numbers, bit for bit, that the action costs held. Only the nodes a legal state can interpolate from are
kept (a turn's live nodes). A learner that gives action costs only (Q-learning) keeps them (``ActionPolicy``).

**Airports** (``partition.Airports``): within ``band`` metres of the exit edge a fine option acts on its own
successor values, kept only for the nodes there; farther out it acts on those of its coarse option. A car counts
as near when all 4 of its corners are. The true costs ``v_true`` are the fine options' own, everywhere: the abstract
MDP reads them where the options start (``options.OptionSet``).

Tables are ``Table`` objects: loaded (read, checked and decompressed by ``ta_torch.store``) the first time they are
used, so a run holds only what it reads.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from ta_torch.grid import UniformGrid
from ta_torch.learners.actions import DEFAULT_CAP
from ta_torch.learners.value_iteration import successor_rows
from ta_torch.sim import N_ACTIONS


class Table:
    """Values at some nodes of a grid: ``(R, *F)`` float32 rows, a row per stored node, loaded on first use.

    Attributes:
        nodes: ``(R,)`` long, the grid node of each row (ascending).
        shape: ``(R, *F)`` of the values.
    """

    def __init__(self, nodes: torch.Tensor, values: torch.Tensor | Callable[[torch.Tensor], None],
                 features: tuple[int, ...]):
        """``values``: the ``(R, *F)`` tensor, or a function that fills a given ``(R, *F)`` float32 tensor (a file's)."""
        self.nodes = nodes
        self.shape = (len(nodes), *features)
        self._values = values if isinstance(values, torch.Tensor) else None
        self._load = None if isinstance(values, torch.Tensor) else values
        self._padded: torch.Tensor | None = None

    @property
    def loaded(self) -> bool:
        return self._padded is not None or self._values is not None

    @property
    def values(self) -> torch.Tensor:
        """``(R, *F)``."""
        return self.padded[:-1]

    @property
    def padded(self) -> torch.Tensor:
        """``(R + 1, *F)``: the values and a last row of ``DEFAULT_CAP``, which nodes the table does not hold read."""
        if self._padded is None:
            self.place(torch.empty(self.shape[0] + 1, *self.shape[1:]))
        return self._padded

    def place(self, out: torch.Tensor) -> None:
        """Hold the padded values in ``out``, an ``(R + 1, *F)`` float32 tensor (a slice of a buffer shared with other
        tables, ``merged.MergedTables``): read into it where not read yet, else copied there."""
        if self._padded is not None:
            out.copy_(self._padded)
        elif self._values is not None:
            out[:-1] = self._values
        else:
            self._load(out[:-1])
        out[-1] = DEFAULT_CAP
        self._padded, self._values, self._load = out, None, None

    def row_of(self, n_nodes: int) -> torch.Tensor:
        """``(n_nodes,)`` long: every node's row, ``R`` (the cap row) for nodes the table does not hold."""
        out = torch.full((n_nodes,), self.shape[0], dtype=torch.long)
        out[self.nodes] = torch.arange(self.shape[0])
        return out


def successor_action_rows(grid: UniformGrid, table: Table, out: torch.Tensor | None = None,
                          offset: int = 0) -> torch.Tensor:
    """``(M, 9)`` long: per node of ``grid`` and action, the row of its successor in ``table`` plus ``offset``; the cap
    row (``R``, plus ``offset``) for actions a stopped car may not take, for successors and nodes the table does not
    hold. Written into ``out`` (an ``(M, 9)`` long tensor) if given. Only the held nodes' successors are computed:
    the others read the cap row whatever their successors."""
    n_rows = table.shape[0]
    rows = table.row_of(grid.n_nodes + 1)  # the banned successor (node M) and nodes not held: row R
    if offset:
        rows += offset
    succ = successor_rows(table.nodes, grid.size[2], grid.size[3], banned=grid.n_nodes)  # (R, 9)
    out = torch.empty(grid.n_nodes, N_ACTIONS, dtype=torch.long) if out is None else out
    out.fill_(n_rows + offset)
    out.index_copy_(0, table.nodes, rows.index_select(0, succ.view(-1)).view(-1, N_ACTIONS))
    return out


class _SuccessorTable:
    """Greedy action costs from successor values ``U (R, G)``: per node and action, the flat index of its successor's
    row in ``U`` (``row * G``; the cap row for actions a stopped car may not take and for nodes the table does not
    hold: ``successor_action_rows``). An action's cost is ``min(1 + U, cap)``: the number the action costs held."""

    def __init__(self, grid: UniformGrid, table: Table):
        self.table = table
        self.action_index = flat_action_index(successor_action_rows(grid, table), table.shape[0] + 1, table.shape[1])

    def costs(self, corners, goal: torch.Tensor) -> torch.Tensor:
        """``(N, 9)`` interpolated action costs of cars with corners ``(N, C)`` following goals ``goal (N,)``."""
        return successor_costs(self.table.padded, self.action_index, corners, goal)


def flat_action_index(rows: torch.Tensor, n_rows: int, n_goals: int) -> torch.Tensor:
    """``(M, 9)``: successor rows ``rows (M, 9)`` of a table ``(n_rows, n_goals)`` as flat positions of each row's
    first value (``row * G``), in int32 where every flat position fits (half the bytes the executor gathers for
    every car at every step), else int64."""
    dtype = torch.int32 if n_rows * n_goals <= torch.iinfo(torch.int32).max else torch.long
    return (rows * n_goals).to(dtype)


def successor_costs(values: torch.Tensor, action_index: torch.Tensor, corners, goal: torch.Tensor) -> torch.Tensor:
    """``(N, 9)`` interpolated action costs ``min(1 + U, cap)`` of cars with corners ``(N, C)`` following goals
    ``goal (N,)``: ``action_index (M, 9)`` is every node's successors' flat positions in ``values (R, G)``
    (``flat_action_index``)."""
    n, c = corners.index.shape
    index = action_index.index_select(0, corners.index.reshape(-1)).view(n, c, N_ACTIONS)
    index.add_(goal.to(index.dtype).view(n, 1, 1))  # the goal is below G
    q = values.view(-1).index_select(0, index.view(-1)).view(n, c, N_ACTIONS).add_(1.0).clamp_(max=DEFAULT_CAP)
    return q.mul_(corners.weight.to(q.dtype).view(n, c, 1)).sum(1)


def interpolate_rows(rows: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """``(N, G)`` from each state's corner rows ``rows (N * C, G)`` and weights ``weight (N, C)``: the weighted rows
    summed corner by corner in order, each product rounded, then each sum (no fused multiply-add: the same numbers
    on every machine and in ``ta_torch.fused``; a batched matrix product chooses its kernel by size)."""
    n, c = weight.shape
    g = rows.shape[1]  # explicit: an empty batch has no size to infer
    parts, w = rows.view(n, c, g), weight.to(rows.dtype)
    out = parts[:, 0] * w[:, :1]
    for k in range(1, c):  # a loop over corners
        out += parts[:, k] * w[:, k:k + 1]
    return out


class SuccessorPolicy:
    """Options acting on successor values (value iteration's flat library)."""

    form = "successor"

    def __init__(self, grid: UniformGrid, succ: Table):
        self.grid, self.succ = grid, succ
        self._tables: _SuccessorTable | None = None

    def tables(self) -> dict[str, Table]:
        return {"succ": self.succ}

    def costs(self, corners, goal: torch.Tensor) -> torch.Tensor:
        if self._tables is None:
            self._tables = _SuccessorTable(self.grid, self.succ)
        return self._tables.costs(corners, goal)


class AirportsPolicy:
    """Fine options near the exit, their coarse options farther out (see the module docstring).

    Attributes:
        fine: ``(R_band, G)`` successor values of the fine options at the nodes within the band.
        coarse: ``(R, G_c)`` successor values of the coarse options.
        parent: ``(G,)`` long, the coarse option each fine option follows far from the exit.
    """

    form = "airports"

    def __init__(self, grid: UniformGrid, fine: Table, coarse: Table, parent: torch.Tensor):
        self.grid, self.fine, self.coarse, self.parent = grid, fine, coarse, parent
        self._near = torch.zeros(grid.n_nodes, dtype=torch.bool)
        self._near[fine.nodes] = True
        self._tables: tuple[_SuccessorTable, _SuccessorTable] | None = None

    def tables(self) -> dict[str, Table]:
        return {"fine": self.fine, "coarse": self.coarse}

    def near(self, corners) -> torch.Tensor:
        """``(N,)``: the cars whose corners all lie within the band."""
        return self._near[corners.index].all(1)

    def costs(self, corners, goal: torch.Tensor) -> torch.Tensor:
        if self._tables is None:
            self._tables = (_SuccessorTable(self.grid, self.fine), _SuccessorTable(self.grid, self.coarse))
        fine, coarse = self._tables
        near = self.near(corners)
        n_near = int(near.sum())
        if n_near == len(goal):
            return fine.costs(corners, goal)
        if n_near == 0:
            return coarse.costs(corners, self.parent.index_select(0, goal))
        out = torch.empty(len(goal), N_ACTIONS)
        for flag, table, goals in ((True, fine, goal), (False, coarse, self.parent.index_select(0, goal))):
            idx = (near == flag).nonzero().flatten()
            part = type(corners)(corners.index.index_select(0, idx), corners.weight.index_select(0, idx))
            out[idx] = table.costs(part, goals.index_select(0, idx))
        return out


class ActionPolicy:
    """Options acting on stored action costs ``q (R, G, A)`` (learners that give no successor values)."""

    form = "action"

    def __init__(self, grid: UniformGrid, q: Table):
        self.grid, self.q = grid, q
        self._rows: torch.Tensor | None = None

    def tables(self) -> dict[str, Table]:
        return {"q": self.q}

    def costs(self, corners, goal: torch.Tensor) -> torch.Tensor:
        if self._rows is None:
            self._rows = self.q.row_of(self.grid.n_nodes)
        n, c = corners.index.shape
        values = self.q.padded
        g = values.shape[1]
        rows = self._rows.index_select(0, corners.index.reshape(-1)).view(n, c)
        q = values.view(-1, N_ACTIONS).index_select(0, (rows * g + goal.view(n, 1)).view(-1)).view(n, c, N_ACTIONS)
        return q.mul_(corners.weight.to(q.dtype).view(n, c, 1)).sum(1)  # q: a fresh gather


Policy = SuccessorPolicy | AirportsPolicy | ActionPolicy


__all__ = [
    "ActionPolicy",
    "AirportsPolicy",
    "Policy",
    "SuccessorPolicy",
    "Table",
    "flat_action_index",
    "interpolate_rows",
    "successor_action_rows",
    "successor_costs",
]
