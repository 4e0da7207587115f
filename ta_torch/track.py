"""Tracks: tiles, poses, inside/exit tests, validation and the standard tracks (SPEC section 2).

Glossary (tile-local frame, the "option frame" of a tile type):
    lx, ly := coordinates in a tile's entry frame, origin at the middle of its entry edge, x along the
              entry heading, y to the left; for a right turn ``ly`` is mirrored (y -> -y) so that every
              turn is tested as a left turn.
    ex, ey := coordinates in the frame of the tile's exit pose (the entry frame of the next tile).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch

from ta_torch.errors import UserError

# Geometry of the tile types in their local frame (metres).
HALF_WIDTH = 0.5  # the track is 1 m wide
TURN_CENTRE_Y = 1.5  # a left turn bends around (0, 1.5)
START_X = 0.05  # the start state lies this far into tile 0 (SPEC section 2)
TURN_R_IN, TURN_R_OUT = 1.0, 2.0
# Boundaries count as inside; a small tolerance keeps nodes and points on walls inside (SPEC section 4).
EPS = 1e-9

TILE_TYPES = ("S", "L", "R")
# Exit pose of each tile type in its own entry frame: (x, y, heading).
EXIT_OFFSET = {"S": (1.0, 0.0, 0.0), "L": (1.5, 1.5, math.pi / 2), "R": (1.5, -1.5, -math.pi / 2)}
CENTRE_LINE = {"S": 1.0, "L": 0.75 * math.pi, "R": 0.75 * math.pi}

STANDARD_TRACKS = {
    "m1": "SSSLSSSS",
    "m2": "SSSLSSRSSSSRSSLSSS",
    "m3": "SSSSSLSLSRSLSLSSSSSL",
    "m4": "SSSSSSSSSSSSSLSSSSSSLSSSSSRSSSSSLSSSSSLSSSSSSSSSSSSSSL",
}


class TrackError(UserError, ValueError):
    """A track definition that cannot be driven; the message names the tile and what is accepted."""


@dataclass(frozen=True)
class Pose:
    """A position (metres) and heading (radians)."""

    x: float
    y: float
    heading: float

    def compose(self, dx: float, dy: float, dh: float) -> Pose:
        c, s = _snap(math.cos(self.heading)), _snap(math.sin(self.heading))
        return Pose(self.x + c * dx - s * dy, self.y + s * dx + c * dy, _wrap(self.heading + dh))


def _snap(value: float) -> float:
    """Round cos/sin of multiples of 90 degrees to exact -1, 0, 1 so that tile poses stay exact."""
    for exact in (-1.0, 0.0, 1.0):
        if abs(value - exact) < 1e-12:
            return exact
    return value


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


class TileTable(NamedTuple):
    """Per-tile constants of a track, each ``(K + 1,)`` (entry ``K``: a straight sentinel at the finish pose).

    Attributes:
        ox, oy: the tile's entry point (m).
        cos, sin: of its entry heading.
        mirror: -1 for a right turn, +1 otherwise.
        is_turn: 1.0 for a turn, 0.0 for a straight.
        mirror_next, is_turn_next: the same of the tile after it.
    """

    ox: torch.Tensor
    oy: torch.Tensor
    cos: torch.Tensor
    sin: torch.Tensor
    mirror: torch.Tensor
    is_turn: torch.Tensor
    mirror_next: torch.Tensor
    is_turn_next: torch.Tensor

    def gather(self, tile: torch.Tensor) -> TileTable:
        """The constants of each car's tile ``(N,)``, each ``(N,)`` (``index_select``: eager CPU advanced
        indexing is some 30x slower here)."""
        return TileTable(*(row.index_select(0, tile) for row in self))


class TileRows:
    """A ``TileTable`` as one ``(K + 1, 8)`` matrix, for the eager step: ``gather`` reads each car's constants in one
    ``index_select`` of rows, not eight of 1-D tables (the same numbers; the columns it returns are strided views)."""

    def __init__(self, table: TileTable):
        self.rows = torch.stack(tuple(table), dim=1)

    def gather(self, tile: torch.Tensor) -> TileTable:
        return TileTable(*self.rows.index_select(0, tile).unbind(1))


@dataclass(frozen=True)
class Track:
    """A validated track: a start pose and a string of tiles laid end to end.

    Attributes:
        tiles: the tile string, e.g. ``"SSSLSSSS"``.
        start: the entry pose of tile 0.
        closed: True when the last exit pose is the start pose (a lap).
        entries: the entry pose of every tile, ``len(tiles)`` of them.
        finish: the exit pose of the last tile (the finish line).
        name: a label for reports (the standard name, or the tile string).
    """

    tiles: str
    start: Pose
    closed: bool
    entries: tuple[Pose, ...]
    finish: Pose
    name: str

    @property
    def n_tiles(self) -> int:
        return len(self.tiles)

    @property
    def centre_line(self) -> float:
        """Length of the centre line in metres."""
        return sum(CENTRE_LINE[t] for t in self.tiles)

    def start_state(self) -> tuple[float, float, float, float]:
        """The SPEC start state: tile 0, local (START_X, 0), heading along the track, velocity 0."""
        p = self.start.compose(START_X, 0.0, 0.0)
        return (p.x, p.y, self.start.heading, 0.0)

    def tile_table(self, dtype: torch.dtype = torch.float64) -> TileTable:
        """Per-tile constants for the batched simulator, each a 1-D ``(K + 1,)`` tensor (inductor gathers 1-D
        tables ten times faster than rows of a matrix). Entry ``K`` is a sentinel (a straight at the finish
        pose) so that ``k + 1`` can be gathered for every tile."""
        types = self.tiles + "S"
        rows = [[p.x, p.y, _snap(math.cos(p.heading)), _snap(math.sin(p.heading)),
                 -1.0 if types[k] == "R" else 1.0, float(types[k] != "S"),
                 -1.0 if types[k + 1] == "R" else 1.0, float(types[k + 1] != "S")]
                for k, p in enumerate(self.entries)]
        rows.append([self.finish.x, self.finish.y, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0])
        return TileTable(*torch.tensor(rows, dtype=dtype).t().contiguous())

    def heading_index(self) -> torch.Tensor:
        """Entry heading of every tile in units of the 10 degree heading lattice, shape ``(K,)``."""
        return torch.tensor([round(p.heading / math.radians(10)) for p in self.entries], dtype=torch.long)


# Predicates are written as signed margins (>= 0 means true) combined with min/max: inductor fuses and
# vectorises min/max and single-condition wheres far better than chains of boolean ``&``/``|``.


def straight_margin(lx: torch.Tensor, ly: torch.Tensor) -> torch.Tensor:
    """Signed margin of a straight tile: ``>= 0`` inside (boundaries included, within ``EPS``)."""
    return torch.minimum(torch.minimum(lx, 1.0 - lx), HALF_WIDTH - ly.abs()) + EPS


def turn_margin(lx: torch.Tensor, ly: torch.Tensor) -> torch.Tensor:
    """Signed margin of a left turn (use mirrored ``ly`` for a right turn): ``>= 0`` inside."""
    r2 = lx * lx + (ly - TURN_CENTRE_Y) ** 2
    radial = torch.minimum(r2 - TURN_R_IN**2, TURN_R_OUT**2 - r2) * 0.25  # ~ metres near the walls
    return torch.minimum(torch.minimum(lx, TURN_CENTRE_Y - ly), radial) + EPS


def tile_margin(lx: torch.Tensor, ly: torch.Tensor, is_turn: torch.Tensor | bool) -> torch.Tensor:
    if isinstance(is_turn, bool):
        return turn_margin(lx, ly) if is_turn else straight_margin(lx, ly)
    return torch.where(is_turn, turn_margin(lx, ly), straight_margin(lx, ly))


def exit_margin(ex: torch.Tensor, ey: torch.Tensor) -> torch.Tensor:
    """``> 0`` when ahead of the exit edge and at most half a track width (plus ``EPS``) to either side."""
    return torch.minimum(ex, HALF_WIDTH + 2 * EPS - ey.abs())


def exit_frame(lx: torch.Tensor, ly: torch.Tensor, is_turn: torch.Tensor | bool):
    """Tile-local (mirrored) point -> coordinates ``(ex, ey)`` in the exit pose's frame."""
    if isinstance(is_turn, bool):
        return (ly - TURN_CENTRE_Y, TURN_CENTRE_Y - lx) if is_turn else (lx - 1.0, ly)
    return torch.where(is_turn, ly - TURN_CENTRE_Y, lx - 1.0), torch.where(is_turn, TURN_CENTRE_Y - lx, ly)


def lay_tiles(tiles: str, start: Pose) -> tuple[list[Pose], Pose]:
    """The entry pose of every tile of ``tiles`` laid end to end from ``start``, and the last exit pose."""
    entries, pose = [], start
    for t in tiles:
        entries.append(pose)
        pose = pose.compose(*EXIT_OFFSET[t])
    return entries, pose


def sample_interior(tile: str, spacing: float = 0.05, margin: float = 1e-3) -> np.ndarray:
    """Points strictly inside a tile in its (unmirrored) local frame, shape ``(P, 2)`` float64."""
    xs = torch.arange(0.0, 2.0 + 1e-9, spacing, dtype=torch.float64)
    ys = torch.arange(-2.0, 2.0 + 1e-9, spacing, dtype=torch.float64)
    gx, gy = torch.meshgrid(xs, ys, indexing="ij")
    gx, gy = gx.flatten(), gy.flatten()
    mirror = -1.0 if tile == "R" else 1.0
    my = gy * mirror
    if tile == "S":
        keep = (gx > margin) & (gx < 1 - margin) & (gy.abs() < HALF_WIDTH - margin)
    else:
        r2 = gx**2 + (my - TURN_CENTRE_Y) ** 2
        keep = (gx > margin) & (my < TURN_CENTRE_Y - margin) & (r2 > (1 + margin) ** 2) & (r2 < (2 - margin) ** 2)
    return torch.stack([gx[keep], gy[keep]], dim=1).numpy()


def first_overlap(tiles: str, entries: list[Pose]) -> tuple[int, int, tuple[float, float]] | None:
    """The first pair ``(i, j)``, ``i < j``, of tiles whose interiors intersect, with a shared point.

    Tile ``j``'s interior samples (every 0.05 m) are tested against tile ``i``'s exact interior, for each pair whose
    bounding boxes come within 2 m. numpy, not torch: the arrays are small and many, and torch's thread pool made
    this 10-40x slower with 2 threads on a busy machine than with 1."""
    samples = {t: sample_interior(t) for t in set(tiles)}
    boxes = []
    for t, pose in zip(tiles, entries):
        pts = samples[t]
        c, s = _snap(math.cos(pose.heading)), _snap(math.sin(pose.heading))
        world = np.stack([pose.x + c * pts[:, 0] - s * pts[:, 1], pose.y + s * pts[:, 0] + c * pts[:, 1]], 1)
        boxes.append((world, world.min(0), world.max(0)))
    for j in range(len(tiles)):
        wj, lo_j, hi_j = boxes[j]
        for i in range(j):
            _, lo_i, hi_i = boxes[i]
            if (lo_j > hi_i + 2.0).any() or (lo_i > hi_j + 2.0).any():
                continue
            pose = entries[i]
            c, s = _snap(math.cos(pose.heading)), _snap(math.sin(pose.heading))
            m = -1.0 if tiles[i] == "R" else 1.0
            dx, dy = wj[:, 0] - pose.x, wj[:, 1] - pose.y
            lx, ly = c * dx + s * dy, m * (-s * dx + c * dy)
            if tiles[i] != "S":
                r2 = lx**2 + (ly - TURN_CENTRE_Y) ** 2
                hit = (lx > 0) & (ly < TURN_CENTRE_Y) & (r2 > 1.0) & (r2 < 4.0)
            else:
                hit = (lx > 0) & (lx < 1) & (np.abs(ly) < HALF_WIDTH)
            if hit.any():
                p = wj[np.flatnonzero(hit)[0]]
                return i, j, (round(float(p[0]), 3), round(float(p[1]), 3))
    return None


def make_track(
    tiles: str,
    start: tuple[float, float, float] | Pose = (0.0, 0.0, 0.0),
    closed: bool | None = None,
    name: str | None = None,
) -> Track:
    """Build and validate a track.

    Args:
        tiles: tile letters, each one of ``S``, ``L``, ``R``.
        start: start pose ``(x, y, heading_degrees)``; the heading must be a multiple of 10 degrees so that
            headings stay on the action lattice.
        closed: ``True`` to require a lap, ``False`` to require an open course, ``None`` to detect it.
        name: report label; defaults to the tile string.

    Raises:
        TrackError: unknown letter, empty string, bad start heading, overlapping tiles, or a track declared
            closed (open) that is not.
    """
    if not isinstance(tiles, str) or not tiles:
        raise TrackError(f"track.tiles must be a non-empty string of S, L, R; got {tiles!r}")
    for k, t in enumerate(tiles):
        if t not in TILE_TYPES:
            raise TrackError(
                f"track.tiles: tile {k} is {t!r}, an unknown tile letter; use S (straight), L (left), R (right)"
            )
    if not isinstance(start, Pose):
        if len(start) != 3:
            raise TrackError(f"track.start must be [x, y, heading_degrees]; got {start!r}")
        x, y, deg = (float(v) for v in start)
        if abs(deg / 10 - round(deg / 10)) > 1e-9:
            raise TrackError(f"track.start heading must be a multiple of 10 degrees; got {deg}")
        start = Pose(x, y, _wrap(math.radians(round(deg / 10) * 10)))
    entries, finish = lay_tiles(tiles, start)
    closes = (
        math.hypot(finish.x - start.x, finish.y - start.y) < 1e-6
        and abs(_wrap(finish.heading - start.heading)) < 1e-6
    )
    if closed is True and not closes:
        raise TrackError(
            f"track {tiles!r} is declared closed but its last exit pose ({finish.x:.3f}, {finish.y:.3f}, "
            f"{math.degrees(finish.heading):.0f} deg) is not the start pose ({start.x:.3f}, {start.y:.3f}, "
            f"{math.degrees(start.heading):.0f} deg); set track.closed=false or fix the tiles"
        )
    if closed is False and closes:
        raise TrackError(f"track {tiles!r} is declared open but its last exit pose is the start pose")
    overlap = first_overlap(tiles, entries)
    if overlap is not None:
        i, j, point = overlap
        raise TrackError(
            f"track {tiles!r}: tile {j} ({tiles[j]!r}) overlaps tile {i} ({tiles[i]!r}) near {point}; "
            "tiles must not overlap"
        )
    return Track(tiles, start, closes, tuple(entries), finish, name or tiles)


def standard_track_tiles(name: str) -> str:
    """The tile string of a standard track (``STANDARD_TRACKS``)."""
    if name not in STANDARD_TRACKS:
        raise TrackError(f"unknown standard track {name!r}; choose one of {', '.join(sorted(STANDARD_TRACKS))}, "
                         "or give track.tiles")
    return STANDARD_TRACKS[name]


def standard_track(name: str) -> Track:
    return make_track(standard_track_tiles(name), name=name)
