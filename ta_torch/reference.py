"""A scalar, pure-Python reference of the racecar MDP (SPEC sections 1-2), one car and one step at a time.

Written from the SPEC text alone, independently of ``sim.py`` and ``track.py`` (it imports neither, nor torch),
so that parity tests compare two readings of the contract. It is slow on purpose: no tables, no batching.

Glossary:
    hi := heading index, the heading in units of 10 degrees, kept in ``[-18, 18)``
    vi := velocity index, the velocity in units of 0.1 m per step, kept in ``[0, 4]``
    (lx, ly) := a point in a tile's entry frame (origin at the middle of the entry edge, x along the entry
                heading, y to the left), with y mirrored for a right turn so that every turn reads as a left one
    (ex, ey) := the same point in the frame of the tile's exit pose
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

TOL = 1e-9  # boundaries count as inside, within this many metres
STEP_DEG = 10
N_HEADINGS = 36
MAX_VI = 4
# Exit pose of each tile type in its entry frame: (dx, dy, heading change in lattice units).
TILE_EXIT = {"S": (1.0, 0.0, 0), "L": (1.5, 1.5, 9), "R": (1.5, -1.5, -9)}

STAY, ADVANCE, FINISH, CRASH = "stay", "advance", "finish", "crash"


def wrap_index(hi: int) -> int:
    """Heading index -> ``[-18, 18)``, i.e. heading in ``[-pi, pi)``."""
    return (hi + N_HEADINGS // 2) % N_HEADINGS - N_HEADINGS // 2


def heading_of(hi: int) -> float:
    return wrap_index(hi) * math.radians(STEP_DEG)


def index_of_heading(heading: float) -> int:
    return wrap_index(round(heading / math.radians(STEP_DEG)))


def cos_sin(hi: int) -> tuple[float, float]:
    """cos and sin of a lattice heading, exact at multiples of 90 degrees."""
    hi = wrap_index(hi)
    exact = {0: (1.0, 0.0), 9: (0.0, 1.0), -18: (-1.0, 0.0), -9: (0.0, -1.0)}
    if hi in exact:
        return exact[hi]
    angle = hi * math.radians(STEP_DEG)
    return math.cos(angle), math.sin(angle)


class Frame(NamedTuple):
    """A tile's entry pose: origin (m), heading index, tile letter."""

    x: float
    y: float
    hi: int
    tile: str


class RefTrack:
    """The tiles of a track laid end to end from a start pose ``(x, y, heading_degrees)``."""

    def __init__(self, tiles: str, start: tuple[float, float, float] = (0.0, 0.0, 0.0)):
        if not tiles or any(t not in TILE_EXIT for t in tiles):
            raise ValueError(f"RefTrack: tiles must be a non-empty string of S, L, R; got {tiles!r}")
        x, y, deg = start
        if deg % STEP_DEG:
            raise ValueError(f"RefTrack: start heading must be a multiple of {STEP_DEG} degrees, got {deg}")
        self.tiles = tiles
        hi = wrap_index(round(deg / STEP_DEG))
        self.frames: list[Frame] = []
        for t in tiles:
            self.frames.append(Frame(x, y, hi, t))
            dx, dy, dh = TILE_EXIT[t]
            c, s = cos_sin(hi)
            x, y, hi = x + c * dx - s * dy, y + s * dx + c * dy, wrap_index(hi + dh)
        self.finish = Frame(x, y, hi, "")
        first = self.frames[0]
        self.closed = math.hypot(x - first.x, y - first.y) < 1e-6 and hi == first.hi

    @property
    def n_tiles(self) -> int:
        return len(self.tiles)

    def start_state(self) -> tuple[float, float, float, float]:
        """Tile 0, local ``(0.05, 0)``, heading along the track, velocity 0."""
        f = self.frames[0]
        c, s = cos_sin(f.hi)
        return (f.x + 0.05 * c, f.y + 0.05 * s, heading_of(f.hi), 0.0)

    def to_local(self, k: int, x: float, y: float) -> tuple[float, float]:
        """World point -> tile ``k``'s entry frame, y mirrored for a right turn."""
        f = self.frames[k]
        c, s = cos_sin(f.hi)
        dx, dy = x - f.x, y - f.y
        lx, ly = c * dx + s * dy, -s * dx + c * dy
        return (lx, -ly) if f.tile == "R" else (lx, ly)

    def to_world(self, k: int, lx: float, ly: float) -> tuple[float, float]:
        """Inverse of ``to_local``."""
        f = self.frames[k]
        if f.tile == "R":
            ly = -ly
        c, s = cos_sin(f.hi)
        return f.x + c * lx - s * ly, f.y + s * lx + c * ly


def inside(tile: str, lx: float, ly: float) -> bool:
    """Is a (mirrored) local point inside a tile of this type? Boundaries count, within ``TOL``."""
    if tile == "S":
        return -TOL <= lx <= 1.0 + TOL and abs(ly) <= 0.5 + TOL
    r = math.hypot(lx, ly - 1.5)
    return lx >= -TOL and ly <= 1.5 + TOL and 1.0 - TOL <= r <= 2.0 + TOL


def exit_coords(tile: str, lx: float, ly: float) -> tuple[float, float]:
    """A (mirrored) local point in the frame of the tile's exit pose (mirrored the same way)."""
    if tile == "S":
        return lx - 1.0, ly
    # L exit pose (1.5, 1.5) heading +90: x_exit along +y, y_exit along -x.
    return ly - 1.5, 1.5 - lx


def beyond_exit(ex: float, ey: float) -> bool:
    """Ahead of the exit edge and at most half the track width to either side."""
    return ex > TOL and abs(ey) <= 0.5 + TOL


class Step(NamedTuple):
    """One reference step: the new state, its tile, whether it finished, and the outcome."""

    x: float
    y: float
    heading: float
    velocity: float
    k: int
    finished: bool
    outcome: str  # STAY, ADVANCE, FINISH or CRASH


def dynamics(heading: float, velocity: float, action: int) -> tuple[int, int]:
    """Steps 1-2 of SPEC section 1: new heading index and velocity index."""
    i, j = divmod(int(action), 3)
    hi = wrap_index(index_of_heading(heading) + (i - 1))
    vi = min(max(round(velocity * 10) + (j - 1), 0), MAX_VI)
    return hi, vi


def step(track: RefTrack, x: float, y: float, heading: float, velocity: float, k: int, action: int) -> Step:
    """One step of one car in tile ``k`` of ``track`` (SPEC sections 1-2)."""
    if not 0 <= action < 9:
        raise ValueError(f"step: action must be in [0, 9), got {action}")
    hi, vi = dynamics(heading, velocity, action)
    v = vi / 10
    c, s = cos_sin(hi)
    nx, ny = x + v * c, y + v * s
    h = heading_of(hi)
    tile = track.tiles[k]
    lx, ly = track.to_local(k, nx, ny)
    if inside(tile, lx, ly):
        return Step(nx, ny, h, v, k, False, STAY)
    ex, ey = exit_coords(tile, lx, ly)
    if beyond_exit(ex, ey):
        if k == track.n_tiles - 1:
            return Step(nx, ny, h, v, k, True, FINISH)
        nlx, nly = track.to_local(k + 1, nx, ny)
        if inside(track.tiles[k + 1], nlx, nly):
            return Step(nx, ny, h, v, k + 1, False, ADVANCE)
    return Step(x, y, h, 0.0, k, False, CRASH)


class OptionStep(NamedTuple):
    """One step in a tile type's option frame: new local state, flags, and the landing point in the exit frame."""

    lx: float
    ly: float
    heading: float
    velocity: float
    terminated: bool
    crashed: bool
    ex: float
    ey: float


def option_step(tile: str, lx: float, ly: float, heading: float, velocity: float, action: int) -> OptionStep:
    """One step in the option frame of ``tile`` (``"S"`` or ``"L"``): the band past the exit edge is drivable."""
    hi, vi = dynamics(heading, velocity, action)
    v = vi / 10
    c, s = cos_sin(hi)
    nx, ny = lx + v * c, ly + v * s
    h = heading_of(hi)
    ex, ey = exit_coords(tile, nx, ny)
    if inside(tile, nx, ny):
        return OptionStep(nx, ny, h, v, False, False, ex, ey)
    if beyond_exit(ex, ey):
        return OptionStep(nx, ny, h, v, True, False, ex, ey)
    return OptionStep(lx, ly, h, 0.0, False, True, ex, ey)


class Mismatch(NamedTuple):
    """Where a trajectory disagrees with the reference: the step index (``-1`` for the header) and why."""

    step: int
    reason: str


def _close(a: list[float], b: list[float], tol: float) -> bool:
    return all(abs(p - q) <= tol for p, q in zip(a, b))


def replay_trajectory(
    trajectory: dict[str, Any], start: tuple[float, float, float] = (0.0, 0.0, 0.0), tol: float = 1e-6
) -> Mismatch | None:
    """Check a trajectory (SPEC section 6 format) step by step against the reference.

    Args:
        trajectory: ``{"track", "states": [[x, y, heading, velocity, k], ...], "actions", "finished", "steps"}``;
            ``steps`` is ``len(actions)``, or null for a lap that did not finish.
        start: the track's start pose ``(x, y, heading_degrees)``.
        tol: tolerance on positions (m) and headings (rad).
    Returns:
        ``None`` when every step matches, else the first ``Mismatch``: step ``i`` is the transition from
        ``states[i]`` (step 0 also covers the start state), ``-1`` a malformed header.
    """
    for key in ("track", "states", "actions", "finished", "steps"):
        if key not in trajectory:
            return Mismatch(-1, f"missing key {key!r}")
    track = RefTrack(trajectory["track"], start)
    states, actions = trajectory["states"], trajectory["actions"]
    if len(states) != len(actions) + 1:
        return Mismatch(-1, f"len(states) = {len(states)} is not len(actions) + 1 = {len(actions) + 1}")
    # an unfinished lap may say ``"steps": null`` (``evaluate.Lap``: a failed lap is never a number of steps)
    if trajectory["steps"] != len(actions) and not (trajectory["steps"] is None and not trajectory["finished"]):
        return Mismatch(-1, f"steps = {trajectory['steps']} but there are {len(actions)} actions")
    x0, y0, h0, v0 = track.start_state()
    first = states[0]
    if not (_close(first[:3], [x0, y0, h0], tol) and abs(first[3] - v0) <= tol and first[4] == 0):
        return Mismatch(0, f"states[0] = {first} is not the start state {[x0, y0, h0, v0, 0]}")
    for i, action in enumerate(actions):
        x, y, h, v, k = states[i]
        got = step(track, x, y, h, v, int(k), int(action))
        want = states[i + 1]
        expected = [got.x, got.y, got.heading, got.velocity, got.k]
        if not (_close(want[:4], expected[:4], tol) and int(want[4]) == got.k):
            return Mismatch(i, f"states[{i + 1}] = {want}, reference gives {expected} ({got.outcome})")
        if got.finished and i != len(actions) - 1:
            return Mismatch(i, f"the car finishes at step {i} but the trajectory goes on")
    finished = bool(actions) and step(track, *states[-2][:4], int(states[-2][4]), int(actions[-1])).finished
    if bool(trajectory["finished"]) != finished:
        return Mismatch(len(actions) - 1, f"finished = {trajectory['finished']} but the reference says {finished}")
    return None
