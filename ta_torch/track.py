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


def _lay(tiles: str, start: Pose) -> tuple[list[Pose], Pose]:
    entries, pose = [], start
    for t in tiles:
        entries.append(pose)
        pose = pose.compose(*EXIT_OFFSET[t])
    return entries, pose


def _sample_interior(tile: str, spacing: float = 0.05, margin: float = 1e-3) -> np.ndarray:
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


def _first_overlap(tiles: str, entries: list[Pose]) -> tuple[int, int, tuple[float, float]] | None:
    """The first pair ``(i, j)``, ``i < j``, of tiles whose interiors intersect, with a shared point.

    Tile ``j``'s interior samples (every 0.05 m) are tested against tile ``i``'s exact interior, for each pair whose
    bounding boxes come within 2 m. numpy, not torch: the arrays are small and many, and torch's thread pool made
    this 10-40x slower with 2 threads on a busy machine than with 1."""
    samples = {t: _sample_interior(t) for t in set(tiles)}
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
    entries, finish = _lay(tiles, start)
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
    overlap = _first_overlap(tiles, entries)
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


# ---- random tracks ----
#
# Glossary (the generator works on an integer lattice, exact for every tile string laid from (0, 0, 0)):
#     lattice pose := (x, y, q): a tile's entry point in half metres, its heading in quarter turns (0..3)
#     cell         := (i, j): the square [i/4, (i+1)/4] x [j/4, (j+1)/4] metres
#     closing[r]   := for every lattice pose, the total weight (the product of RANDOM_WEIGHTS over its letters) of the
#                     strings of exactly r more tiles that end on the start pose (0, 0, 0), overlaps ignored, scaled
#                     to a maximum of 1; a (4, 2a + 1, 2a + 1) float64 array indexed [q, x + a, y + a]

# Draw weights of the tile letters: three straights in four, as on m1-m4 (83 of their 100 tiles are straights);
# the turns split evenly between left and right. A lap is drawn from the same weights conditioned on closing.
RANDOM_WEIGHTS = {"S": 0.75, "L": 0.125, "R": 0.125}
RANDOM_MAX_TILES = 100
RANDOM_ATTEMPTS = 50  # fresh draws of a track before the generator gives up
_LATTICE_STEP = {"S": (2, 0, 0), "L": (3, 3, 1), "R": (3, -3, -1)}  # exit pose in the entry frame (half m, quarters)


def _rotate(i: int, j: int, q: int) -> tuple[int, int]:
    """A lattice vector turned by ``q`` quarter turns counter-clockwise."""
    for _ in range(q % 4):
        i, j = -j, i
    return i, j


def _local_cells(kind: str) -> tuple[tuple[int, int], ...]:
    """Every cell whose interior meets the tile's interior, in its unturned entry frame (quarter metres).

    A straight's interior is exactly its 4 x 4 cells. A turn keeps each cell of its 2 m x 2 m box whose distances to
    the centre (0, 1.5) overlap the open interval (1, 2) m: a cover of the quarter annulus, a little larger than it
    (squared distances in sixteenths of a square metre, so the test is exact integers)."""
    if kind == "S":
        return tuple((i, j) for i in range(4) for j in range(-2, 2))
    cells = []
    for i in range(8):
        for j in range(-2, 6):  # y from -0.5 m to the centre's 1.5 m
            near = i * i + (6 - (j + 1)) ** 2  # the cell's nearest point to the centre (x >= 0, y <= 1.5)
            far = (i + 1) ** 2 + (6 - j) ** 2
            if near < 64 and far > 16:
                cells.append((i, j))
    if kind == "R":  # the mirror image (y -> -y): cell j covers [j, j + 1], its image [-j - 1, -j]
        cells = [(i, -j - 1) for i, j in cells]
    return tuple(cells)


def _turned_cells(kind: str, q: int) -> tuple[tuple[int, int], ...]:
    """``_local_cells`` turned by ``q`` quarter turns: cell (i, j) covers [i, i+1] x [j, j+1], and a quarter turn maps
    that square onto [-j-1, -j] x [i, i+1], the cell (-j - 1, i)."""
    out = []
    for i, j in _local_cells(kind):
        for _ in range(q % 4):
            i, j = -j - 1, i
        out.append((i, j))
    return tuple(out)


_CELLS = {(kind, q): _turned_cells(kind, q) for kind in TILE_TYPES for q in range(4)}


def _advance(pose: tuple[int, int, int], kind: str) -> tuple[int, int, int]:
    """The exit lattice pose of a tile of type ``kind`` entered at ``pose``."""
    x, y, q = pose
    dx, dy, dq = _LATTICE_STEP[kind]
    rx, ry = _rotate(dx, dy, q)
    return x + rx, y + ry, (q + dq) % 4


def tile_cells(kind: str, pose: tuple[int, int, int]) -> list[tuple[int, int]]:
    """The cells a tile entered at a lattice pose covers (world quarter metres): two tiles whose interiors meet
    share a cell, so tiles that share none do not overlap (a turn's cover is slightly larger than the turn)."""
    x, y, q = pose
    return [(2 * x + i, 2 * y + j) for i, j in _CELLS[(kind, q)]]


def _closing_table(n: int) -> list:
    """``closing[0..n]`` (see the glossary), built backwards: ``closing[r + 1](p) = sum_t w_t closing[r](p + t)``.

    A tile moves at most 3 half metres along each axis, so ``closing[r]`` is zero beyond ``3 r``, and the car, ``n - r``
    tiles from the start, is never beyond ``3 (n - r)``: the arrays grow by 3 up to ``r = ceil(n / 2)`` and shrink by
    3 after it (each is exact within its radius, because the next one reads 3 further). At most ``12 n^3`` floats.
    """
    first = np.zeros((4, 1, 1))
    first[0, 0, 0] = 1.0
    table, half = [first], -(-n // 2)
    for r in range(n):
        prev = table[-1]
        a = (prev.shape[1] - 1) // 2
        b = a + 3 if r < half else a - 3  # the next radius
        padded = np.zeros((4, 2 * a + 13, 2 * a + 13))  # prev with 6 zeros around: offset a + 6
        padded[:, 6:-6, 6:-6] = prev
        nxt = np.zeros((4, 2 * b + 1, 2 * b + 1))
        lo = a + 6 - b  # padded index of coordinate -b
        for q in range(4):
            for kind, (dx, dy, dq) in _LATTICE_STEP.items():
                rx, ry = _rotate(dx, dy, q)
                nxt[q] += RANDOM_WEIGHTS[kind] * padded[(q + dq) % 4, lo + rx:lo + rx + 2 * b + 1,
                                                        lo + ry:lo + ry + 2 * b + 1]
        top = nxt.max()
        table.append(nxt / top if top > 0 else nxt)
    return table


def _closing_weight(table: list, pose: tuple[int, int, int], r: int) -> float:
    array = table[r]
    a = (array.shape[1] - 1) // 2
    x, y, q = pose
    return float(array[q, x + a, y + a]) if abs(x) <= a and abs(y) <= a else 0.0


def _weighted_order(weights: dict[str, float], draws) -> list[str]:
    """The letters of ``weights`` (all > 0) in a random order, each next one drawn with probability proportional to
    its weight among those left."""
    left, order = dict(weights), []
    while left:
        u = next(draws) * sum(left.values())
        for t, w in left.items():
            u -= w
            if u < 0:
                break
        order.append(t)  # the last letter if rounding left u >= 0
        del left[t]
    return order


def _draw_tiles(n: int, table: list | None, draws, budget: int) -> str | None:
    """One depth-first draw, tile by tile. The next tile is drawn among those that overlap no tile laid so far, with
    probability proportional to its weight, times (for a lap) the weight of the ways to close from its exit in the
    tiles left (``table``: ``_closing_table(n)`` for a lap, None for a course), and never (for a course) ending on the
    start pose; at a dead end it backs up. None when ``budget`` tiles were laid without finishing."""
    closed = table is not None
    origin = (0, 0, 0)
    poses, tiles, placed, occupied = [origin], [], [], set()

    def candidates(pose: tuple[int, int, int], left: int) -> list[str]:
        weights = {}
        for t in TILE_TYPES:
            nxt = _advance(pose, t)
            w = RANDOM_WEIGHTS[t] * (_closing_weight(table, nxt, left - 1) if closed else 1.0)
            if w <= 0 or (not closed and left == 1 and nxt == origin):
                continue
            if occupied.isdisjoint(tile_cells(t, pose)):
                weights[t] = w
        return _weighted_order(weights, draws)

    stack = [candidates(origin, n)]
    while stack:
        if not stack[-1]:  # a dead end: take the last tile back
            stack.pop()
            if not tiles:
                return None
            tiles.pop()
            poses.pop()
            occupied.difference_update(placed.pop())
            continue
        budget -= 1
        if budget < 0:
            return None
        t = stack[-1].pop(0)
        cells = tile_cells(t, poses[-1])
        tiles.append(t)
        placed.append(cells)
        occupied.update(cells)
        poses.append(_advance(poses[-1], t))
        if len(tiles) == n:
            return "".join(tiles)
        stack.append(candidates(poses[-1], n - len(tiles)))
    return None


def _uniforms(seed_text: str):
    """An endless stream of uniform [0, 1) floats from an explicit ``torch.Generator`` seeded by ``seed_text``."""
    import hashlib

    gen = torch.Generator().manual_seed(int.from_bytes(hashlib.sha256(seed_text.encode()).digest()[:8], "little"))
    while True:
        yield from torch.rand(1024, generator=gen, dtype=torch.float64).tolist()


def lap_exists(n_tiles: int) -> bool:
    """Whether some closed track has exactly ``n_tiles`` tiles (overlaps ignored: an even number, 4 or more)."""
    return n_tiles >= 1 and _closing_weight(_closing_table(n_tiles), (0, 0, 0), n_tiles) > 0


def first_cover_overlap(tiles: str) -> tuple[int, int] | None:
    """The first pair ``(i, j)``, ``i < j``, of tiles laid from the start pose whose cell covers (``tile_cells``)
    share a cell, or None. Tiles that overlap always share a cell; tiles that share one need not overlap (a turn's
    cover is a little larger than the turn), so this is a fast check that can only be stricter than ``make_track``'s."""
    pose, owner = (0, 0, 0), {}
    for j, t in enumerate(tiles):
        for cell in tile_cells(t, pose):
            if cell in owner:
                return owner[cell], j
            owner[cell] = j
        pose = _advance(pose, t)
    return None


def closes(tiles: str) -> bool:
    """Whether a string of S, L, R tiles ends on its start pose (a lap), from the lattice alone (no validation)."""
    pose = (0, 0, 0)
    for t in tiles:
        pose = _advance(pose, t)
    return pose == (0, 0, 0)


def random_tiles(n_tiles: int, seed: int, closed: bool | None = None) -> str:
    """A random valid tile string of ``n_tiles`` tiles: no overlaps, S/L/R drawn with ``RANDOM_WEIGHTS``.

    A course is a weighted random walk; a lap is drawn from the same walk conditioned on closing in exactly
    ``n_tiles`` tiles. Tiles are laid one by one and checked against a cell cover of the tiles laid so far
    (``tile_cells``), backing up at dead ends; a draw that gets stuck is dropped and redrawn. The result is validated
    by ``make_track`` from the start pose (0, 0, 0), and a string it refused would be redrawn too: the generator never
    returns an invalid track. The same ``(n_tiles, seed, closed)`` gives the same string; the random stream is
    seeded from ``n_tiles`` and ``seed`` together, so tracks of different lengths are not prefixes of one another.

    Args:
        n_tiles: number of tiles, 1 to ``RANDOM_MAX_TILES``.
        seed: any integer.
        closed: True for a lap (the last exit pose is the start pose), False for an open course, None to let the
            seed choose (a lap with probability 1/2 where a lap of ``n_tiles`` tiles exists, else a course).

    Raises:
        TrackError: ``n_tiles`` or ``seed`` is not a whole number in range, ``closed`` is not true, false or null, no
            lap has ``n_tiles`` tiles, or none was drawn in ``RANDOM_ATTEMPTS`` attempts.
    """
    if isinstance(n_tiles, bool) or not isinstance(n_tiles, int) or not 1 <= n_tiles <= RANDOM_MAX_TILES:
        raise TrackError(f"track.n_tiles must be a whole number from 1 to {RANDOM_MAX_TILES}; got {n_tiles!r}")
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise TrackError(f"track.seed must be a whole number; got {seed!r}")
    if closed not in (None, True, False):
        raise TrackError(f"track.closed must be true, false or null; got {closed!r}")
    draws = _uniforms(f"random_tiles:{n_tiles}:{seed}")
    if closed is None:
        closed = lap_exists(n_tiles) and next(draws) < 0.5
    elif closed and not lap_exists(n_tiles):
        raise TrackError(f"track.closed=true: no closed track has {n_tiles} tiles (a lap has an even number of "
                         "tiles, 4 or more); choose another track.n_tiles, or track.closed=null")
    table = _closing_table(n_tiles) if closed else None
    for _ in range(RANDOM_ATTEMPTS):
        tiles = _draw_tiles(n_tiles, table, draws, budget=20 * n_tiles + 100)
        if tiles is None:
            continue
        try:
            make_track(tiles, closed=closed)
        except TrackError:  # the cover is stricter than make_track's check, so this is a safety net only
            continue
        return tiles
    kind = "closed" if closed else "open"
    raise TrackError(f"could not draw a {kind} track of {n_tiles} tiles without overlaps in {RANDOM_ATTEMPTS} "
                     f"attempts (track.seed={seed}); try another track.seed or track.n_tiles, or track.closed=null")


def random_track(n_tiles: int, seed: int, closed: bool | None = None,
                 start: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Track:
    """``make_track(random_tiles(n_tiles, seed, closed), start)``, named ``random_<n_tiles>_<seed>``."""
    return make_track(random_tiles(n_tiles, seed, closed), start, closed, name=f"random_{n_tiles}_{seed}")
