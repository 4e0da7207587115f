"""What a car sees and where an episode starts, batched over cars (shared by the single and the vector environment).

Two observation kinds (``OBSERVATIONS``), both ``float32``:

- ``"global"``, 5 numbers: ``(x, y, heading, v, k)``, the SPEC state as it is: world metres, radians in
  ``[-pi, pi)``, metres per step, the tile index.
- ``"local"``, 16 numbers that do not depend on where the tile lies on the track, so that a network can reuse what
  it learned in one tile in every tile of the same type, on any track. ``to_local`` maps the car into its tile's
  option frame (SPEC section 4; a right turn is mirrored into a left one: ``y -> -y``, ``heading -> -heading``;
  the actions are **not** recoded, the one-hot tile type says which way the frame is turned):

  ====  ==========================  ======================================================================
  idx   name                        meaning
  ====  ==========================  ======================================================================
  0, 1  ``lx - 1``, ``ly - 0.5``    option-frame position (m), shifted so that a turn's 2 m x 2 m box is
                                    ``[-1, 1]^2`` (a straight is ``[-1, 0] x [-1, 0]``)
  2, 3  ``cos h``, ``sin h``        option-frame heading (relative to the tile's entry heading)
  4     ``v / 0.4``                 speed in ``[0, 1]``
  5     ``u / 0.5``                 lateral offset from the centre line, positive to the left (a turn: its
                                    inside), in ``[-1, 1]`` on the track
  6     ``p``                       progress along the tile's centre line, 0 at the entry edge, 1 at the exit
  7, 8  ``cos d``, ``sin d``        heading relative to the centre line's direction at the car
  9-11  one-hot tile type           S, L, R of the car's tile
  12-15 one-hot next tile           S, L, R of the next tile, or the finish line after the last tile
  ====  ==========================  ======================================================================

  Every entry stays in ``[-2, 2]`` (past the finish line a state may leave ``[-1, 1]`` by up to 0.4 m).

Starts (``STARTS``): ``"spec"`` is the SPEC start state (tile 0, local ``(0.05, 0)``, at rest); ``"uniform"``
spreads starts over the whole track (exploring starts): a tile uniformly, a point uniformly inside it (by area), a
heading within 90 degrees of the centre line and any speed, on the lattices.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from gymnasium import spaces

from ta_torch.errors import UserError
from ta_torch.frames import TrackFrames
from ta_torch.sim import HEADING_STEP, MAX_SPEED, N_SPEEDS, start_states, wrap_index
from ta_torch.track import HALF_WIDTH, STANDARD_TRACKS, TURN_CENTRE_Y, TURN_R_IN, TURN_R_OUT, Track, make_track

OBSERVATIONS = ("local", "global")
STARTS = ("spec", "uniform")
LOCAL_SIZE = 16
TYPE_CODES = {"S": 0, "L": 1, "R": 2}
FINISH_CODE = 3
BOUND = 2.0  # every local entry lies in [-BOUND, BOUND]


class EnvError(UserError, ValueError):
    """An environment argument that cannot run; the message names the argument and what is accepted."""


def resolve_track(track: str | Track) -> Track:
    """A ``Track``, a standard track's name (``m1``..``m4``) or any tile string -> a validated ``Track``.

    A string with anything but capital letters is taken for a name: an unknown one raises ``EnvError`` naming the
    standard tracks; capital letters are tiles, and ``make_track`` names a letter other than S, L, R."""
    if isinstance(track, Track):
        return track
    if not isinstance(track, str):
        raise EnvError(f"track must be a standard track name ({', '.join(STANDARD_TRACKS)}) or a tile string; "
                       f"got {track!r}")
    if track in STANDARD_TRACKS:
        return make_track(STANDARD_TRACKS[track], name=track)
    if not (track.isalpha() and track.isupper()):  # a name, not tiles (make_track explains a wrong tile letter)
        raise EnvError(f"unknown track name {track!r}; standard tracks are {', '.join(STANDARD_TRACKS)}, or pass a "
                       f"tile string like 'SSLS'")
    return make_track(track)


def check_choice(key: str, value: str, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise EnvError(f"{key}={value!r} is unknown; choose one of {', '.join(choices)}")
    return value


class Observer:
    """Observations of cars on one track: ``observer(state (N, 4) float64, tile (N,) long) -> (N, D) float32``."""

    def __init__(self, track: Track, kind: str = "local"):
        self.kind = check_choice("observation", kind, OBSERVATIONS)
        self.track = track
        self.frames = TrackFrames(track)
        codes = torch.tensor([TYPE_CODES[t] for t in track.tiles])
        self.type_code = codes
        self.next_code = torch.cat([codes[1:], torch.tensor([FINISH_CODE])])
        self.is_turn = codes > 0
        # (K, 7): the one-hot current type (S, L, R) and next type (S, L, R, finish) of every tile
        self.one_hot = torch.cat([torch.eye(3, dtype=torch.float64)[codes],
                                  torch.eye(4, dtype=torch.float64)[self.next_code]], 1)
        self.space = self._space()

    def _space(self) -> spaces.Box:
        if self.kind == "local":
            return spaces.Box(-BOUND, BOUND, (LOCAL_SIZE,), np.float32)
        xs, ys = [], []
        for pose in (*self.track.entries, self.track.finish):
            xs.append(pose.x)
            ys.append(pose.y)
        margin = 2.5  # a turn reaches 2 m from its entry pose, and a finishing step 0.4 m past the finish line
        low = np.array([min(xs) - margin, min(ys) - margin, -math.pi, 0.0, 0.0], np.float32)
        high = np.array([max(xs) + margin, max(ys) + margin, math.pi, MAX_SPEED, self.track.n_tiles - 1], np.float32)
        return spaces.Box(low, high, dtype=np.float32)

    def __call__(self, state: torch.Tensor, tile: torch.Tensor) -> torch.Tensor:
        if self.kind == "global":
            return torch.cat([state, tile[:, None].to(state.dtype)], 1).float()
        return self.local(state, tile)

    def local(self, state: torch.Tensor, tile: torch.Tensor) -> torch.Tensor:
        """The 16 tile-local features (module docstring), ``(N, 16)`` float32."""
        local = self.frames.to_local(state, tile)
        lx, ly, h, v = local.unbind(1)
        turn = self.is_turn.index_select(0, tile)
        # centre-line coordinates: a straight's x and y; a turn's angle swept around (0, 1.5) and radius
        theta = torch.atan2(lx, TURN_CENTRE_Y - ly)
        radius = torch.hypot(lx, TURN_CENTRE_Y - ly)
        centre_r = (TURN_R_IN + TURN_R_OUT) / 2
        u = torch.where(turn, centre_r - radius, ly)
        p = torch.where(turn, theta / (math.pi / 2), lx)
        d = h - torch.where(turn, theta, 0.0)
        out = torch.cat([
            torch.stack([lx - 1.0, ly - 0.5, torch.cos(h), torch.sin(h), v / MAX_SPEED, u / HALF_WIDTH, p,
                         torch.cos(d), torch.sin(d)], 1),
            self.one_hot.index_select(0, tile),
        ], 1)
        return out.clamp(-BOUND, BOUND).float()


class Starts:
    """Where episodes start: ``starts.sample(n, generator) -> (state (n, 4) float64, tile (n,) long)``."""

    def __init__(self, track: Track, kind: str = "spec"):
        self.kind = check_choice("start", kind, STARTS)
        self.track = track
        self.frames = TrackFrames(track)
        self.is_turn = torch.tensor([t != "S" for t in track.tiles])

    def sample(self, n: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        if self.kind == "spec":
            return start_states(self.track, n)
        tile = torch.randint(0, self.track.n_tiles, (n,), generator=generator)
        turn = self.is_turn.index_select(0, tile)
        a = torch.rand(n, generator=generator, dtype=torch.float64)
        b = torch.rand(n, generator=generator, dtype=torch.float64)
        m = 1e-3  # strictly inside: a millimetre clear of every wall and edge
        # a turn by area: radius^2 uniform between the walls, the angle swept uniform over the quarter
        radius = torch.sqrt((TURN_R_IN + m) ** 2 + b * ((TURN_R_OUT - m) ** 2 - (TURN_R_IN + m) ** 2))
        theta = m + a * (math.pi / 2 - 2 * m)
        lx = torch.where(turn, radius * torch.sin(theta), m + a * (1 - 2 * m))
        ly = torch.where(turn, TURN_CENTRE_Y - radius * torch.cos(theta), -HALF_WIDTH + m + b * (1 - 2 * m))
        tangent = torch.where(turn, torch.round(theta / HEADING_STEP), 0.0)
        offset = torch.randint(-9, 10, (n,), generator=generator).double()
        h = wrap_index(tangent + offset) * HEADING_STEP
        speed = torch.randint(0, N_SPEEDS, (n,), generator=generator).double() / 10.0  # /10 keeps 0.3 exact
        state = self.frames.to_world(torch.stack([lx, ly, h, speed], 1), tile)
        return state, tile


def torch_generator(np_random: np.random.Generator) -> torch.Generator:
    """A ``torch.Generator`` seeded from a Gymnasium ``np_random`` (so ``reset(seed=...)`` fixes both)."""
    return torch.Generator().manual_seed(int(np_random.integers(0, 2**62)))
