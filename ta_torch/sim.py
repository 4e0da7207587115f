"""The batched racecar simulator (SPEC sections 1-2): one pure step for N cars, no loop over cars.

Glossary:
    s = (x, y, th, v) := position (m), heading th (rad, in [-pi, pi)), velocity v (m per step)
    k                 := index of the tile a car is in
    a = 3 i + j       := action; d_th = (i - 1) * 10 deg, d_v = (j - 1) * 0.1
"""

from __future__ import annotations

import hashlib
import json
import math
from typing import NamedTuple

import torch

from ta_torch.track import (
    EPS,
    EXIT_OFFSET,
    HALF_WIDTH,
    START_X,
    TURN_CENTRE_Y,
    TURN_R_IN,
    TURN_R_OUT,
    TileRows,
    TileTable,
    Track,
    exit_frame,
    exit_margin,
    tile_margin,
)

# The dynamics constants, in one place.
HEADING_STEP = math.radians(10.0)  # rad per heading change
N_HEADINGS = 36  # heading lattice size
SPEED_STEP = 0.1  # m per step per speed change
MAX_SPEED = 0.4
N_SPEEDS = 5  # 0, 0.1, ..., 0.4
N_ACTIONS = 9
STRAIGHT_ON = 5  # keep the heading, speed up (i = 1, j = 2): the same action in a mirrored frame
DYNAMICS = {
    "heading_step_deg": 10.0, "speed_step": SPEED_STEP, "max_speed": MAX_SPEED, "n_actions": N_ACTIONS,
    "half_width": 0.5, "turn_radii": [1.0, 2.0],
}
DYNAMICS_REVISION = 1  # bump by hand when the step's rules change but no constant below does


def dynamics_version(definition: dict) -> str:
    """A short digest (12 hex digits) of a JSON of everything the dynamics depend on."""
    return hashlib.sha256(json.dumps(definition, sort_keys=True).encode()).hexdigest()[:12]


# Everything a stored table depends on through the simulator: the constants above, the lattices, the track
# geometry and its tolerance, the start pose. Every stored file is keyed by its digest (``ta_torch.store``).
DYNAMICS_DEFINITION = {
    "revision": DYNAMICS_REVISION, "dynamics": DYNAMICS,
    "heading_lattice": [HEADING_STEP, N_HEADINGS], "speed_lattice": [SPEED_STEP, N_SPEEDS, MAX_SPEED],
    "eps": EPS, "start_x": START_X, "half_width": HALF_WIDTH, "turn_centre_y": TURN_CENTRE_Y,
    "turn_radii": [TURN_R_IN, TURN_R_OUT], "exit_offset": EXIT_OFFSET,
}
DYNAMICS_VERSION = dynamics_version(DYNAMICS_DEFINITION)


def action_deltas(action: torch.Tensor, dtype: torch.dtype = torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
    """Action ``(N,)`` -> heading change and speed change in lattice units, each ``(N,)`` in {-1, 0, 1}.

    Float arithmetic on purpose: vectorised int64 division is several times slower on CPU.
    """
    af = action.to(dtype)
    i = torch.floor((af + 0.5) / 3.0)
    return i - 1.0, af - 3.0 * i - 1.0


def wrap_index(index: torch.Tensor) -> torch.Tensor:
    """Heading lattice index (float holding integers) -> ``[-18, 18)``, by ``remainder`` (exact on integers)."""
    half = N_HEADINGS // 2
    return torch.remainder(index + half, N_HEADINGS) - half


def heading_index(heading: torch.Tensor) -> torch.Tensor:
    """Heading (rad) -> lattice index in ``[-18, 18)`` (float tensor holding integers)."""
    return wrap_index(torch.round(heading / HEADING_STEP))


class Move(NamedTuple):
    """Steps 1-3 of the SPEC: the attempted move, before legality."""

    x: torch.Tensor
    y: torch.Tensor
    heading: torch.Tensor
    speed: torch.Tensor


# cos and sin of every lattice heading, indexed by ``h_idx + 18``: a gather is far cheaper than float64 trig.
_LATTICE = torch.arange(-(N_HEADINGS // 2), N_HEADINGS // 2, dtype=torch.float64) * HEADING_STEP
COS_TABLE, SIN_TABLE = torch.cos(_LATTICE), torch.sin(_LATTICE)


def move(state: torch.Tensor, action: torch.Tensor) -> Move:
    """Apply steps 1-3 (heading, velocity, position) to ``(N, 4)`` states; headings and speeds stay exact."""
    d_heading, d_speed = action_deltas(action)
    h_idx = wrap_index(torch.round(state[:, 2] / HEADING_STEP) + d_heading)
    v_idx = (torch.round(state[:, 3] / SPEED_STEP) + d_speed).clamp(0, N_SPEEDS - 1)
    heading = h_idx * HEADING_STEP
    speed = v_idx / 10.0 if SPEED_STEP == 0.1 else v_idx * SPEED_STEP  # /10 keeps 0.3 exact
    lookup = (h_idx + N_HEADINGS // 2).long()
    cos, sin = COS_TABLE.index_select(0, lookup), SIN_TABLE.index_select(0, lookup)
    return Move(state[:, 0] + speed * cos, state[:, 1] + speed * sin, heading, speed)


class StepResult(NamedTuple):
    """Result of one track step for N cars.

    Attributes:
        state: ``(N, 4)`` new states; a crash keeps the old position and the new heading, velocity 0.
        tile: ``(N,)`` tile index after the step (the finishing state keeps the last tile).
        finished: ``(N,)`` crossed the last tile's exit edge.
        crashed: ``(N,)`` the move was illegal.
        advanced: ``(N,)`` the car moved into tile ``k + 1`` (its option terminated).
    """

    state: torch.Tensor
    tile: torch.Tensor
    finished: torch.Tensor
    crashed: torch.Tensor
    advanced: torch.Tensor


def to_local(x: torch.Tensor, y: torch.Tensor, ox: torch.Tensor, oy: torch.Tensor, c: torch.Tensor,
             s: torch.Tensor, mirror: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """World points -> the (mirrored) local frame of a tile with entry point ``(ox, oy)``, heading ``(c, s)``."""
    dx, dy = x - ox, y - oy
    return c * dx + s * dy, mirror * (c * dy - s * dx)


# Outcome codes of a step: the car stays in its tile, moves into the next, finishes, or crashes.
STAY, ADVANCE, FINISH, CRASH = 0, 1, 2, 3


def track_step(table: TileTable, n_tiles: int, state: torch.Tensor, tile: torch.Tensor,
               action: torch.Tensor) -> StepResult:
    """One step of N cars on a track.

    Args:
        table: ``Track.tile_table()``, float64 rows of ``K + 1`` entries.
        n_tiles: K.
        state: ``(N, 4)`` float64 states ``(x, y, heading, velocity)``.
        tile: ``(N,)`` long tile index of each car.
        action: ``(N,)`` long actions in ``[0, 9)``.
    """
    t = table.gather(tile)
    is_turn, is_turn_next = t.is_turn > 0.5, t.is_turn_next > 0.5
    mv = move(state, action)
    lx, ly = to_local(mv.x, mv.y, t.ox, t.oy, t.cos, t.sin, t.mirror)
    ex, ey = exit_frame(lx, ly, is_turn)
    # Entry frame of tile k + 1 (mirrored for its own type): un-mirror with k's sign, mirror with k+1's.
    ny = ey * t.mirror * t.mirror_next
    last = tile == n_tiles - 1
    onward = torch.where(last, torch.ones_like(ex), tile_margin(ex, ny, is_turn_next))
    code = torch.where(
        tile_margin(lx, ly, is_turn) >= 0, STAY,
        torch.where(torch.minimum(exit_margin(ex, ey), onward) > 0, torch.where(last, FINISH, ADVANCE), CRASH),
    )
    legal = code != CRASH
    advanced = code == ADVANCE
    new_state = torch.stack([
        torch.where(legal, mv.x, state[:, 0]), torch.where(legal, mv.y, state[:, 1]), mv.heading,
        torch.where(legal, mv.speed, 0.0),
    ], dim=1)
    return StepResult(new_state, tile + advanced.long(), code == FINISH, ~legal, advanced)


class OptionStepResult(NamedTuple):
    """Result of one step in a tile type's option frame, where the band past the exit edge is drivable.

    Attributes:
        state: ``(N, 4)`` new local states ``(lx, ly, heading, velocity)``.
        terminated: ``(N,)`` the car entered the termination set (past the exit edge).
        crashed: ``(N,)``.
        exit: ``(N, 2)`` the landing point ``(ex, ey)`` in the exit frame (meaningful where terminated).
    """

    state: torch.Tensor
    terminated: torch.Tensor
    crashed: torch.Tensor
    exit: torch.Tensor


def option_step(state: torch.Tensor, action: torch.Tensor, is_turn: bool) -> OptionStepResult:
    """One step of N cars in the option frame of a straight (``is_turn=False``) or left turn."""
    mv = move(state, action)
    ex, ey = exit_frame(mv.x, mv.y, is_turn)
    code = torch.where(tile_margin(mv.x, mv.y, is_turn) >= 0, STAY,
                       torch.where(exit_margin(ex, ey) > 0, ADVANCE, CRASH))
    legal = code != CRASH
    new_state = torch.stack([
        torch.where(legal, mv.x, state[:, 0]), torch.where(legal, mv.y, state[:, 1]), mv.heading,
        torch.where(legal, mv.speed, 0.0),
    ], dim=1)
    return OptionStepResult(new_state, code == ADVANCE, ~legal, torch.stack([ex, ey], dim=1))


class TrackSim:
    """A track's constants bound to the batched step; ``compile=True`` fuses it with ``torch.compile``."""

    def __init__(self, track: Track, compile: bool = False):
        self.track = track
        self.n_tiles = track.n_tiles
        self.table = track.tile_table()
        self._step, self._gathered = track_step, TileRows(self.table)
        if compile:  # inductor gathers the 1-D tables faster than rows of a matrix
            self._step, self._gathered = torch.compile(track_step, dynamic=True, fullgraph=True), self.table

    def step(self, state: torch.Tensor, tile: torch.Tensor, action: torch.Tensor) -> StepResult:
        return self._step(self._gathered, self.n_tiles, state, tile, action)

    def start(self, n: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
        """``n`` cars at the start state (``start_states``)."""
        return start_states(self.track, n)

    def crash_ahead(self, state: torch.Tensor, tile: torch.Tensor) -> torch.Tensor | None:
        """``(N,)``: True for stopped cars that would crash speeding up straight on (``STRAIGHT_ON``), which lands
        them back in the same state; ``None`` when no car is stopped (the common case costs one comparison)."""
        stopped = (state[:, 3] < SPEED_STEP / 2).nonzero().flatten()
        if len(stopped) == 0:
            return None
        out = torch.zeros(state.shape[0], dtype=torch.bool)
        action = torch.full((len(stopped),), STRAIGHT_ON, dtype=torch.long)
        out[stopped] = self.step(state.index_select(0, stopped), tile.index_select(0, stopped), action).crashed
        return out


def start_states(track: Track, n: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """``n`` cars at the SPEC start state (tile 0, local ``(0.05, 0)``, heading along the track, at rest):
    ``(n, 4)`` float64 states and ``(n,)`` tiles."""
    state = torch.tensor(track.start_state(), dtype=torch.float64).expand(n, 4).clone()
    return state, torch.zeros(n, dtype=torch.long)
