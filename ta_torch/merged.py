"""Both option sets of a library in one numbering (``MergedTables``): what the option executor reads on a track of
straights and turns, one gather per table."""

from __future__ import annotations

import torch

from ta_torch.grid import Corners, PlanarLocator
from ta_torch.option_tables import (
    SuccessorPolicy,
    flat_action_index,
    interpolate_rows,
    successor_action_rows,
    successor_costs,
)
from ta_torch.sim import N_ACTIONS

KINDS = ("S", "L")  # the merged numbering's order, straight then turn (``options.TILE_KINDS``; options imports this)


class MergedTables:
    """Both option sets of a library in one numbering, so that a batch of cars on straights and turns reads each
    table in one gather (``executor.OptionExecutor``): the nodes of "S" then those of "L" (``node_offset``), and the
    rows of each set's padded table (its cap row included) likewise, in one buffer that the sets' ``Table`` objects hold
    too (no copy where placed before they are read, ``options.OptionLibrary.read``). The same numbers and the same
    arithmetic as each set's own tables, bit for bit; only where both sets act on successor values over grids that
    differ in size alone (``supports``).

    Attributes:
        sets: the library's option sets by kind (``options.OptionSet``, which this module does not import: the
            library holds its merged tables).
        size: ``(2, d)`` long grid sizes of "S" and "L"; node_offset: ``(2,)`` long.
        locator: the ``grid.PlanarLocator`` of both grids.
    """

    def __init__(self, sets: dict):
        self.sets = sets
        straight, turn = sets["S"], sets["L"]
        self.grid = straight.grid
        self.size = torch.tensor([straight.grid.size, turn.grid.size])
        self.node_offset = torch.tensor([0, straight.grid.n_nodes])
        g = self.grid  # the tile grids' pattern: (x, y) interpolated, heading and velocity exact
        self.locator = PlanarLocator(g.low, g.spacing, self.size, g.periodic, g.exact)
        self.n_goals = straight.n_goals
        self._parts: dict[str, torch.Tensor] = {}
        self._action_index: torch.Tensor | None = None
        self._true_rows: torch.Tensor | None = None

    @staticmethod
    def supports(sets: dict) -> bool:
        """Whether both sets act on successor values over grids that differ in size alone, with as many goals,
        of the pattern ``grid.PlanarLocator`` locates in (every tile grid this project makes)."""
        if not all(k in sets for k in KINDS):
            return False
        straight, turn = sets["S"], sets["L"]
        a, b = straight.grid, turn.grid
        return (isinstance(straight.policy, SuccessorPolicy) and isinstance(turn.policy, SuccessorPolicy)
                and straight.n_goals == turn.n_goals
                and (a.low, a.spacing, a.periodic, a.exact) == (b.low, b.spacing, b.periodic, b.exact)
                and PlanarLocator.supports(torch.tensor([a.size, b.size]), a.periodic, a.exact))

    def part(self, name: str) -> torch.Tensor:
        """``(R_S + 1 + R_L + 1, G)``: table ``name`` ("succ" or "v_true") of both sets, back to back, placed in one
        buffer on first use (``Table.place``)."""
        if name not in self._parts:
            tables = [self.sets[k].tables()[name] for k in KINDS]
            out = torch.empty(sum(t.shape[0] + 1 for t in tables), *tables[0].shape[1:])
            start = 0
            for t in tables:  # a loop over the two tile types
                t.place(out[start:start + t.shape[0] + 1])
                start += t.shape[0] + 1
            self._parts[name] = out
        return self._parts[name]

    @property
    def action_index(self) -> torch.Tensor:
        """``(M_S + M_L, 9)``: the flat position of the successor row of every node and action in the merged
        successor values (``option_tables._SuccessorTable``, ``flat_action_index``)."""
        if self._action_index is None:
            straight, turn = self.sets["S"], self.sets["L"]
            m, r = straight.grid.n_nodes, straight.policy.succ.shape[0] + 1
            rows = torch.empty(m + turn.grid.n_nodes, N_ACTIONS, dtype=torch.long)
            successor_action_rows(straight.grid, straight.policy.succ, rows[:m])
            successor_action_rows(turn.grid, turn.policy.succ, rows[m:], offset=r)
            self._action_index = flat_action_index(rows, r + turn.policy.succ.shape[0] + 1, self.n_goals)
        return self._action_index

    @property
    def true_rows(self) -> torch.Tensor:
        """``(M_S + M_L,)`` long: the row of every node in the merged true costs."""
        if self._true_rows is None:
            straight, turn = self.sets["S"], self.sets["L"]
            self._true_rows = torch.cat([straight.v_true.row_of(straight.grid.n_nodes),
                                         turn.v_true.row_of(turn.grid.n_nodes) + straight.v_true.shape[0] + 1])
        return self._true_rows

    def locate(self, local: torch.Tensor, turn: torch.Tensor) -> Corners:
        """Corners ``(N, C)`` in the merged node numbering of option-frame states ``(N, 4)`` on tiles of type
        ``turn (N,)`` (long, 1 for "L")."""
        corners = self.locator(local, turn)
        return Corners(corners.index.add_(self.node_offset.index_select(0, turn)[:, None]), corners.weight)

    def action_costs(self, corners: Corners, goal: torch.Tensor) -> torch.Tensor:
        """``(N, 9)`` interpolated action costs of goals ``goal (N,)`` (``option_tables._SuccessorTable.costs``)."""
        return successor_costs(self.part("succ"), self.action_index, corners, goal)

    def true_costs(self, corners: Corners) -> torch.Tensor:
        """``(N, G)`` every option's true cost (``options.OptionSet.true_costs_all_goals``)."""
        rows = self.part("v_true").index_select(0, self.true_rows.index_select(0, corners.index.reshape(-1)))
        return interpolate_rows(rows, corners.weight)


__all__ = ["KINDS", "MergedTables"]
