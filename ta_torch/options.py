"""Relativised region options: one option set per tile type (straight, left turn), batched over goals.

A right turn reuses the left-turn set through the mirror homomorphism (``frames``). Executing option ``g``
on a track: map the car into its tile's option frame, act greedily on the interpolated action costs of ``g``
(never standing still), recode the action back (``i -> 2 - i`` in a right turn): ``executor.OptionExecutor``.

What a set stores and the forms greedy execution reads (successor values, airports, action costs):
``ta_torch.option_tables``; both sets in one numbering: ``ta_torch.merged``; learning a library:
``ta_torch.option_learning``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import torch

from ta_torch.domain import GridSpacing
from ta_torch.grid import UniformGrid
from ta_torch.learners.actions import greedy
from ta_torch.merged import MergedTables
from ta_torch.option_tables import ActionPolicy, Policy, Table, interpolate_rows
from ta_torch.partition import Partition, PseudoReward

TILE_KINDS = ("S", "L")  # the two option sets; "R" tiles use "L" mirrored


@dataclass
class OptionSet:
    """The G options of one tile type.

    Attributes:
        kind: "S" or "L".
        grid: the tile type's value grid.
        policy: what greedy execution reads (``SuccessorPolicy``, ``AirportsPolicy`` or ``ActionPolicy``).
        v_true: ``(R, G)`` true cost (expected steps to terminate) of each option's greedy policy at the stored nodes.
    """

    kind: str
    grid: UniformGrid
    policy: Policy
    v_true: Table
    _true_rows: torch.Tensor | None = field(default=None, repr=False)

    @classmethod
    def from_q(cls, kind: str, q: torch.Tensor, v_true: torch.Tensor, grid: UniformGrid) -> OptionSet:
        """An option set of action costs ``q (G, M, A)`` and true costs ``v_true (G, M)`` at every node."""
        nodes = torch.arange(grid.n_nodes)
        return cls(kind, grid, ActionPolicy(grid, Table(nodes, q.permute(1, 0, 2), q.shape[::2])),
                   Table(nodes, v_true.t(), (v_true.shape[0],)))

    @property
    def n_goals(self) -> int:
        return self.v_true.shape[1]

    def tables(self) -> dict[str, Table]:
        """Every table of the set by name (``v_true`` and the policy's)."""
        return {**self.policy.tables(), "v_true": self.v_true}

    def greedy_actions(self, local: torch.Tensor, goal: torch.Tensor,
                       crash_ahead: torch.Tensor | None = None) -> torch.Tensor:
        """Option-frame actions ``(N,)`` of cars at option-frame states ``(N, 4)`` following options ``goal (N,)``:
        greedy on the interpolated action costs, never staying stopped (``learners.actions.greedy``)."""
        return greedy(self.policy.costs(self.grid.locate(local), goal), local[:, 3], crash_ahead)

    def true_costs_all_goals(self, local: torch.Tensor) -> torch.Tensor:
        """``(N, G)`` every option's true cost at option-frame states ``(N, 4)``: one ``(C, G)`` gather and a
        batched ``(1, C) @ (C, G)`` product per state (the same values as ``grid.interpolate`` on ``v_true``)."""
        corners = self.grid.locate(local)
        return interpolate_rows(self.true_costs_at_nodes(corners.index.reshape(-1)), corners.weight)

    def true_costs_of(self, corners, goal: torch.Tensor) -> torch.Tensor:
        """``(N,)`` the true cost of option ``goal[i]`` at the state with corners ``corners`` ``(N, C)`` (``grid.locate``
        of option-frame states): ``true_costs_all_goals`` of that option alone, up to float rounding."""
        n, c = corners.index.shape
        rows = self._rows().index_select(0, corners.index.reshape(-1)).view(n, c)
        values = self.v_true.padded.view(-1).index_select(0, (rows * self.n_goals + goal[:, None]).view(-1)).view(n, c)
        return (values * corners.weight.to(values.dtype)).sum(1)

    def true_costs_at_nodes(self, node: torch.Tensor) -> torch.Tensor:
        """``(N, G)`` every option's true cost at grid nodes ``node (N,)``: the stored values (the cap at nodes the set
        does not hold)."""
        return self.v_true.padded.index_select(0, self._rows().index_select(0, node))

    def _rows(self) -> torch.Tensor:
        """``(M,)`` long: every grid node's row of ``v_true.padded`` (made once)."""
        if self._true_rows is None:
            self._true_rows = self.v_true.row_of(self.grid.n_nodes)
        return self._true_rows


@dataclass
class OptionLibrary:
    """Both option sets and what defines them (checked against every run that loads them).

    ``fingerprint``: set when the library was read from or written to a file (``library.library_fingerprint``
    then needs no tensor); ``path``: that file (the option model of the DP is kept beside it).
    """

    spacing: GridSpacing
    partition: Partition
    pseudo: PseudoReward
    learner: dict
    sets: dict[str, OptionSet]
    stats: dict = field(default_factory=dict)
    fingerprint: str | None = None
    path: Path | None = field(default=None, compare=False)
    _merged: MergedTables | None = field(default=None, repr=False, compare=False)

    def merged(self) -> MergedTables:
        """Both sets' tables in one numbering (``MergedTables``; requires ``MergedTables.supports``), kept."""
        if self._merged is None:
            self._merged = MergedTables(self.sets)
        return self._merged

    @property
    def n_goals(self) -> int:
        return self.partition.n_cells

    def read(self, kinds=TILE_KINDS, names: tuple[str, ...] | None = None) -> None:
        """Read (and check and decompress) now the tables of the option sets of ``kinds`` not read yet: all of them,
        or those ``names`` (``"v_true"``: the true costs alone); with both sets' successor values, their merged
        successor rows too (``MergedTables.action_index``: an index of the library's, not of a track)."""
        if all(k in kinds for k in TILE_KINDS) and MergedTables.supports(self.sets):
            for name in ("succ", "v_true"):  # both sets' tables read into one buffer each (no copy later)
                if names is None or name in names:
                    self.merged().part(name)
            if names is None or "succ" in names:  # and the successor rows of every node, which running options reads
                self.merged().action_index  # noqa: B018 - building it is the point
        for kind in kinds:
            for name, table in self.sets[kind].tables().items():
                if names is None or name in names:
                    table.padded  # noqa: B018 - reading it is the point


def track_kinds(tiles: str) -> tuple[str, ...]:
    """The option sets a track's tiles use."""
    return tuple(kind for kind in TILE_KINDS if any((tile == "S") == (kind == "S") for tile in tiles))


__all__ = [
    "TILE_KINDS",
    "OptionLibrary",
    "OptionSet",
    "track_kinds",
]
