"""Random tracks (``track=random``): ``random_tiles`` draws a valid tile string (no overlaps, S/L/R drawn with
``RANDOM_WEIGHTS``), ``random_track`` builds it; with the lattice checks the generator uses (``tile_cells``,
``first_cover_overlap``, ``closes``, ``lap_exists``).
"""

from __future__ import annotations

import functools

import numpy as np
import torch

from ta_torch.track import TILE_TYPES, Track, TrackError, make_track

# Glossary (the generator works on an integer lattice, exact for every tile string laid from (0, 0, 0)):
#     lattice pose := (x, y, q): a tile's entry point in half metres, its heading in quarter turns (0..3)
#     cell         := (i, j): the square [i/4, (i+1)/4] x [j/4, (j+1)/4] metres
#     closing[r]   := for every lattice pose, the total weight (the product of RANDOM_WEIGHTS over its letters) of the
#                     strings of exactly r more tiles that end on the start pose (0, 0, 0), overlaps ignored, scaled
#                     to a maximum of 1; a (4, 2a + 1, 2a + 1) float64 array indexed [q, x + a, y + a]

# Draw weights of the tile letters: three straights in four, as on m1-m4 (83 of their 100 tiles are straights);
# the turns split evenly between left and right. A lap is drawn from the same weights conditioned on closing.
RANDOM_WEIGHTS = {"S": 0.75, "L": 0.125, "R": 0.125}
RANDOM_MAX_TILES = 400
RANDOM_EXACT_TILES = 100  # laps up to this length are drawn from the uncapped closing weights (ClosingTable)
CLOSING_MAX_RADIUS = 3 * (RANDOM_EXACT_TILES // 2)  # half metres (75 m): the widest array of a 100-tile lap's table
CLOSING_SEGMENT = 20  # ClosingTable keeps every 20th array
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


def _closing_step(prev: np.ndarray, b: int) -> np.ndarray:
    """``closing[r + 1]`` of radius ``b`` from ``closing[r]`` (``prev``, of radius ``a``, ``|b - a| <= 3``):
    ``closing[r + 1](p) = sum_t w_t closing[r](p + t)``, scaled to a maximum of 1."""
    a = (prev.shape[1] - 1) // 2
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
    return nxt / top if top > 0 else nxt


class ClosingTable:
    """``closing[0..n]`` (see the glossary) for the draw of an ``n``-tile lap; ``table[r]`` is ``closing[r]``.

    Built backwards, ``closing[r + 1](p) = sum_t w_t closing[r](p + t)``. A tile moves at most 3 half metres along
    each axis, so ``closing[r]`` is zero beyond ``3 r``, and the car, ``n - r`` tiles from the start, is never beyond
    ``3 (n - r)``: the arrays grow by 3 up to ``r = ceil(n / 2)`` and shrink by 3 after it (each is exact within its
    radius, because the next one reads 3 further). Their radius is also capped at ``CLOSING_MAX_RADIUS``, which no
    lap of up to ``RANDOM_EXACT_TILES`` tiles reaches: a longer lap is drawn among those whose poses all stay within
    that many half metres of the start (``closing[r]`` then weighs those paths only). Only every
    ``CLOSING_SEGMENT``-th array is kept; the others are recomputed from it, a segment at a time, when read (the
    draw reads ``r`` downwards, a few up when it backs up), so memory stays at ``n / CLOSING_SEGMENT +
    2 CLOSING_SEGMENT`` arrays of at most ``4 (2 CLOSING_MAX_RADIUS + 1)^2`` floats whatever ``n``.
    """

    def __init__(self, n: int):
        self.n, self._half = n, -(-n // 2)
        first = np.zeros((4, 1, 1))
        first[0, 0, 0] = 1.0
        self._kept, self._segments = {0: first}, {}
        array = first
        for r in range(1, n + 1):
            array = _closing_step(array, self.radius(r))
            if r % CLOSING_SEGMENT == 0:
                self._kept[r] = array

    def radius(self, r: int) -> int:
        """The radius (half metres) of ``closing[r]``'s array."""
        return min(3 * r, 3 * (2 * self._half - r), CLOSING_MAX_RADIUS)

    def __len__(self) -> int:
        return self.n + 1

    def __getitem__(self, r: int) -> np.ndarray:
        if not 0 <= r <= self.n:
            raise IndexError(f"closing[{r}] of a {self.n}-tile table")
        start = r - r % CLOSING_SEGMENT
        if start == r:
            return self._kept[r]
        segment = self._segments.pop(start, None)
        if segment is None:
            segment, array = [], self._kept[start]
            for k in range(start + 1, min(start + CLOSING_SEGMENT, self.n + 1)):
                array = _closing_step(array, self.radius(k))
                segment.append(array)
            if len(self._segments) >= 2:  # the two segments read last: backing up across a boundary is cheap
                self._segments.pop(next(iter(self._segments)))
        self._segments[start] = segment  # read last
        return segment[r - start - 1]


@functools.lru_cache(maxsize=2)
def closing_table(n: int) -> ClosingTable:
    """``closing[0..n]`` (``ClosingTable``); the last two are kept (``lap_exists`` and the draw read the same)."""
    return ClosingTable(n)


def closing_weight(table: ClosingTable, pose: tuple[int, int, int], r: int) -> float:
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


def draw_tiles(n: int, table: ClosingTable | None, draws, budget: int) -> str | None:
    """One depth-first draw, tile by tile. The next tile is drawn among those that overlap no tile laid so far, with
    probability proportional to its weight, times (for a lap) the weight of the ways to close from its exit in the
    tiles left (``table``: ``closing_table(n)`` for a lap, None for a course), and never (for a course) ending on the
    start pose; at a dead end it backs up. None when ``budget`` tiles were laid without finishing."""
    closed = table is not None
    origin = (0, 0, 0)
    poses, tiles, placed, occupied = [origin], [], [], set()

    def candidates(pose: tuple[int, int, int], left: int) -> list[str]:
        weights = {}
        for t in TILE_TYPES:
            nxt = _advance(pose, t)
            w = RANDOM_WEIGHTS[t] * (closing_weight(table, nxt, left - 1) if closed else 1.0)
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
    return n_tiles >= 1 and closing_weight(closing_table(n_tiles), (0, 0, 0), n_tiles) > 0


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
    table = closing_table(n_tiles) if closed else None
    for _ in range(RANDOM_ATTEMPTS):
        tiles = draw_tiles(n_tiles, table, draws, budget=20 * n_tiles + 100)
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
