"""What a low-level learner learns on: value grids over tile frames and a simulator as the transition model.

Two domains share one small interface (``blocks``, ``step``, ``locate``, ``sample``):
- ``OptionDomain``: one tile type in its option frame, the band past the exit edge drivable and terminal,
  ``G`` goals (one per goal cell) whose terminal costs are the pseudo-rewards;
- ``TrackDomain``: the flat baseline over a whole track, one grid per tile (SPEC section 4: a closed track's
  start line is both start and finish, so positions alone would mix a lap's first and last step).

Values are **costs** (steps to go, i.e. minus the return). A terminal transition lands on "terminal node"
``n_nodes + t``: ``t`` is the goal cell for options and 0 (the finish) for the track.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import torch

from ta_torch.errors import UserError
from ta_torch.frames import TrackFrames
from ta_torch.grid import Corners, UniformGrid, locate
from ta_torch.partition import Partition, PseudoReward
from ta_torch.sim import (
    HEADING_STEP,
    MAX_SPEED,
    N_ACTIONS,
    SPEED_STEP,
    STRAIGHT_ON,
    option_step,
    start_states,
    track_step,
)
from ta_torch.track import TURN_CENTRE_Y, Track

ACTIONS = torch.arange(N_ACTIONS)
# Actions that keep a stopped car stopped (j = 0 or 1): a self-loop, never optimal under a cost per step.
KEEPS_SPEED_OR_SLOWS = (ACTIONS % 3) <= 1


class DomainError(UserError, ValueError):
    """A grid spacing that cannot run; the message names the key and what would be accepted."""


@dataclass(frozen=True)
class GridSpacing:
    """Value-grid spacing: metres in x and y, degrees of heading, velocity units (SPEC section 4)."""

    dx: float = 0.05
    dy: float = 0.05
    dh_deg: float = 10.0
    dv: float = 0.1

    def __post_init__(self):
        for key in ("dx", "dy", "dh_deg", "dv"):
            value = getattr(self, key)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise DomainError(f"grid.{key} must be a positive number; got {value!r}")
        for key in ("dx", "dy"):
            ratio = 0.5 / getattr(self, key)
            if abs(ratio - round(ratio)) > 1e-6:
                raise DomainError(
                    f"grid.{key}={getattr(self, key)} must divide 0.5 m so that walls and edges lie on grid lines "
                    "(e.g. 0.05, 0.1, 0.25)"
                )
        for key, lattice, unit in (("dh_deg", 10.0, "degrees"), ("dv", SPEED_STEP, "m per step")):
            ratio = lattice / getattr(self, key)
            if abs(ratio - round(ratio)) > 1e-6:
                raise DomainError(
                    f"grid.{key}={getattr(self, key)} is inconsistent with the action lattice: it must divide "
                    f"{lattice} {unit} (e.g. {lattice}, {lattice / 2})"
                )

    def tile_grid(self, is_turn: bool) -> UniformGrid:
        """Grid over a straight (1 m x 1 m) or a turn's 2 m x 2 m box in the option frame, ``(x, y, th, v)``."""
        extent = 2.0 if is_turn else 1.0
        return UniformGrid(
            low=(0.0, -0.5, -math.pi, 0.0),
            spacing=(self.dx, self.dy, math.radians(self.dh_deg), self.dv),
            size=(round(extent / self.dx) + 1, round(extent / self.dy) + 1, round(360 / self.dh_deg),
                  round(MAX_SPEED / self.dv) + 1),
            periodic=(False, False, True, False),
            exact=(False, False, True, True),
        )


def live_nodes(grid: UniformGrid, is_turn: bool) -> torch.Tensor:
    """Flat indices of nodes that can be a corner of a point in the tile: within one cell diagonal of it.

    Farther nodes can never be read by interpolation of a legal state; they stay at the cap and are skipped.
    """
    xy = grid.node_coords()[:, :2]
    if not is_turn:
        return torch.arange(grid.n_nodes)
    x, y = xy[:, 0], xy[:, 1]
    r = torch.hypot(x, y - TURN_CENTRE_Y)
    gap = torch.stack([-x, y - TURN_CENTRE_Y, 1.0 - r, r - 2.0], 1).amax(1)
    diag = math.hypot(grid.spacing[0], grid.spacing[1]) + 1e-9
    return torch.nonzero(gap <= diag).flatten()


def progress(local: torch.Tensor, is_turn: bool) -> torch.Tensor:
    """How far along a tile a point is, in its option frame: x for a straight, the angle swept around the
    turn's centre for a turn. Blocks list their nodes from the exit backwards so that value iteration's
    chunk-by-chunk (Gauss-Seidel) sweeps carry values against the flow of traffic in one pass."""
    if not is_turn:
        return local[:, 0]
    return torch.atan2(local[:, 0], TURN_CENTRE_Y - local[:, 1])


class Block(NamedTuple):
    """A set of nodes solved together; later blocks' values do not depend on earlier ones.

    Attributes:
        nodes: ``(n,)`` global node indices.
        state: ``(n, 4)`` the nodes' states in the domain's state space.
        tile: ``(n,)`` tile of each node (0 in an option domain).
    """

    nodes: torch.Tensor
    state: torch.Tensor
    tile: torch.Tensor


class Transition(NamedTuple):
    """One step of N cars, with where each landed on the value grid.

    Attributes:
        state, tile: the next states ``(N, 4)`` and tiles ``(N,)``.
        terminal: ``(N,)`` long, the terminal index reached (goal cell, or 0 = finish), or -1.
        corners: ``(N, C)`` global node indices and weights of the landing point; a terminal landing points at
            node ``n_nodes + terminal`` with weight one.
    """

    state: torch.Tensor
    tile: torch.Tensor
    terminal: torch.Tensor
    corners: Corners


def stall_mask(speed: torch.Tensor, crash_ahead: torch.Tensor | None = None) -> torch.Tensor:
    """``(N, A)`` True where an action is excluded: at zero speed, the actions that keep the car stopped.

    Those are standing still (``j < 2``) and, where ``crash_ahead (N,)`` says that speeding up straight on crashes,
    that too: the crash lands the car back in the same state. Speeding up while turning stays allowed, so a stopped
    car always has an action (it turns away from the wall, crashing or not).
    """
    stopped = speed < SPEED_STEP / 2
    mask = stopped[:, None] & KEEPS_SPEED_OR_SLOWS[None, :]
    if crash_ahead is not None:
        mask[:, STRAIGHT_ON] |= stopped & crash_ahead
    return mask


def _terminal_corners(corners: Corners, terminal: torch.Tensor, n_nodes: int) -> Corners:
    done = terminal >= 0
    index = torch.where(done[:, None], torch.zeros_like(corners.index), corners.index)
    index[:, 0] = torch.where(done, n_nodes + terminal, index[:, 0])
    weight = torch.where(done[:, None], torch.zeros_like(corners.weight), corners.weight)
    weight[:, 0] = torch.where(done, torch.ones_like(weight[:, 0]), weight[:, 0])
    return Corners(index, weight)


class OptionDomain:
    """One tile type's option frame with ``G = n_cells`` goals (SPEC sections 3-4)."""

    def __init__(self, is_turn: bool, spacing: GridSpacing, partition: Partition, pseudo: PseudoReward):
        self.is_turn = is_turn
        self.spacing = spacing
        self.partition = partition
        self.grid = spacing.tile_grid(is_turn)
        self.n_nodes = self.grid.n_nodes
        self.n_terminal = partition.n_cells
        self.n_goals = partition.n_cells
        self.terminal_cost = pseudo.matrix(partition)  # (cells, G)
        self.live = live_nodes(self.grid, is_turn)
        self.exit_heading = math.pi / 2 if is_turn else 0.0

    def blocks(self) -> list[Block]:
        states = self.grid.node_coords()[self.live]
        order = progress(states, self.is_turn).argsort(descending=True, stable=True)
        return [Block(self.live[order], states[order], torch.zeros(len(self.live), dtype=torch.long))]

    def locate(self, state: torch.Tensor, tile: torch.Tensor | None = None) -> Corners:
        return self.grid.locate(state)

    def step(self, state: torch.Tensor, tile: torch.Tensor, action: torch.Tensor) -> Transition:
        out = option_step(state, action, self.is_turn)
        cell = self.partition.cell(out.exit[:, 1], out.state[:, 2] - self.exit_heading, out.state[:, 3])
        terminal = torch.where(out.terminated, cell, -1)
        corners = _terminal_corners(self.grid.locate(out.state), terminal, self.n_nodes)
        return Transition(out.state, tile, terminal, corners)

    @property
    def n_tiles(self) -> int:
        """One tile: the option frame (a curriculum over tiles has nothing to order here)."""
        return 1

    def tile_sizes(self) -> torch.Tensor:
        """``(1,)`` float: the relative size of the one tile (see ``TrackDomain.tile_sizes``)."""
        return torch.ones(1, dtype=torch.float64)

    def sample(self, n: int, generator: torch.Generator,
               tile: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``n`` states uniform over the live cells' positions and lattice headings and speeds (``tile``, if
        given, can only be tile 0)."""
        return _sample_near_nodes(self.grid, self.grid.node_coords()[self.live], n, generator), torch.zeros(
            n, dtype=torch.long)


def _sample_near_nodes(grid: UniformGrid, nodes: torch.Tensor, n: int, generator: torch.Generator) -> torch.Tensor:
    pick = torch.randint(0, len(nodes), (n,), generator=generator)
    state = nodes[pick].clone()
    jitter = (torch.rand(n, 2, generator=generator, dtype=torch.float64) - 0.5) * torch.tensor(grid.spacing[:2])
    state[:, :2] += jitter
    state[:, 2] = torch.randint(-18, 18, (n,), generator=generator).double() * HEADING_STEP
    state[:, 3] = torch.randint(0, 5, (n,), generator=generator).double() * SPEED_STEP
    return state


class TrackDomain:
    """The flat baseline: one grid per tile (in the tile's option frame), the finish the only terminal."""

    def __init__(self, track: Track, spacing: GridSpacing):
        self.track = track
        self.spacing = spacing
        self.frames = TrackFrames(track)
        self.grids = {t: spacing.tile_grid(t) for t in (False, True)}
        turns = torch.tensor([t != "S" for t in track.tiles])
        sizes = torch.tensor([self.grids[bool(t)].n_nodes for t in turns])
        self.offset = torch.cat([torch.zeros(1, dtype=torch.long), sizes.cumsum(0)])
        self.n_nodes = int(self.offset[-1])
        self.n_terminal = 1
        self.n_goals = 1
        self.terminal_cost = torch.zeros(1, 1)
        self.tile_size = torch.stack([torch.tensor(self.grids[bool(t)].size) for t in turns])  # (K, 4)
        self._live = {t: live_nodes(self.grids[t], t) for t in (False, True)}
        self._coords = {t: self.grids[t].node_coords() for t in (False, True)}
        self.table = track.tile_table()
        self._is_turn = torch.tensor([t != "S" for t in track.tiles])

    def blocks(self) -> list[Block]:
        """One block per tile, last tile first: a car only ever moves into the next tile."""
        out = []
        for k in reversed(range(self.track.n_tiles)):
            turn = self.track.tiles[k] != "S"
            live = self._live[turn]
            live = live[progress(self._coords[turn][live], turn).argsort(descending=True, stable=True)]
            tile = torch.full((len(live),), k, dtype=torch.long)
            state = self.frames.to_world(self._coords[turn][live], tile)
            out.append(Block(live + self.offset[k], state, tile))
        return out

    def locate(self, state: torch.Tensor, tile: torch.Tensor) -> Corners:
        """World states ``(N, 4)`` in tiles ``(N,)`` -> corners in the concatenated per-tile grids."""
        local = self.frames.to_local(state, tile)
        grid = self.grids[False]
        c = locate(local, grid.low, grid.spacing, self.tile_size[tile], grid.periodic, grid.exact)
        return Corners(c.index + self.offset[tile][:, None], c.weight)

    def step(self, state: torch.Tensor, tile: torch.Tensor, action: torch.Tensor) -> Transition:
        out = track_step(self.table, self.track.n_tiles, state, tile, action)
        terminal = torch.where(out.finished, 0, -1)
        safe_tile = out.tile.clamp(max=self.track.n_tiles - 1)
        corners = _terminal_corners(self.locate(out.state, safe_tile), terminal, self.n_nodes)
        return Transition(out.state, out.tile, terminal, corners)

    @property
    def n_tiles(self) -> int:
        return self.track.n_tiles

    def tile_sizes(self) -> torch.Tensor:
        """``(K,)`` float: each tile's live node count relative to a straight's (a turn is about 2.5 times as
        large): learners that spend a budget per tile scale it by this."""
        straight = len(self._live[False])
        return torch.tensor([len(self._live[t != "S"]) / straight for t in self.track.tiles], dtype=torch.float64)

    def start(self, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``n`` cars at the SPEC start state (``sim.start_states``)."""
        return start_states(self.track, n)

    def sample(self, n: int, generator: torch.Generator,
               tile: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``n`` states uniform over tiles (or in the given tiles ``(n,)``), then over each tile's live cells,
        headings and speeds."""
        if tile is None:
            tile = torch.randint(0, self.track.n_tiles, (n,), generator=generator)
        local = torch.empty(n, 4, dtype=torch.float64)
        for turn in (False, True):  # two tile shapes: a loop over types, not cars
            mask = self._is_turn[tile] == turn
            m = int(mask.sum())
            if m:
                local[mask] = _sample_near_nodes(self.grids[turn], self._coords[turn][self._live[turn]], m, generator)
        return self.frames.to_world(local, tile), tile
