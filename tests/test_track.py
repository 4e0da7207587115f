"""Tracks (SPEC section 2): the standard tracks, validation errors, and step invariants on random tracks."""

from __future__ import annotations

import functools
import math

import pytest
import torch
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from reference_sim import CRASH, RefTrack, inside
from reference_sim import step as ref_step

from ta_torch.sim import TrackSim
from ta_torch.track import STANDARD_TRACKS, TrackError, make_track, standard_track

DEG10 = math.radians(10)

# SPEC section 2 table: name -> (closed, centre line in metres).
SPEC_TABLE = {"m1": (False, 9.4), "m2": (False, 23.4), "m3": (True, 28.1), "m4": (True, 62.1)}


cached_track = functools.cache(standard_track)  # validation (the overlap search) takes a while on m4


@pytest.mark.parametrize("name", sorted(SPEC_TABLE))
def test_standard_tracks(name):
    closed, length = SPEC_TABLE[name]
    track = cached_track(name)
    assert track.closed is closed
    assert track.centre_line == pytest.approx(length, abs=0.05)
    assert track.n_tiles == len(STANDARD_TRACKS[name])
    assert RefTrack(STANDARD_TRACKS[name]).closed is closed  # the reference lays the tiles the same way


def test_closed_track_ends_at_start_pose():
    for name in ("m3", "m4"):
        track = cached_track(name)
        assert math.hypot(track.finish.x - track.start.x, track.finish.y - track.start.y) < 1e-9


@pytest.mark.parametrize(
    ("tiles", "kwargs", "fragments"),
    [
        pytest.param("SSXS", {}, ["tile 2", "'X'"], id="unknown-letter"),
        pytest.param("SsS", {}, ["tile 1", "'s'"], id="lower-case-letter"),
        pytest.param("", {}, ["non-empty"], id="empty"),
        pytest.param("LLLLL", {}, ["tile 4", "tile 0", "overlap"], id="overlap-circle"),
        pytest.param("SLLSLLS", {}, ["tile 6", "tile 0", "overlap"], id="overlap-loop"),
        pytest.param("SSSSLLLLLL", {}, ["tile 7", "tile 2", "overlap"], id="overlap-spiral"),
        pytest.param("SSSS", {"closed": True}, ["declared closed", "start pose"], id="declared-closed-but-open"),
        pytest.param("LLLL", {"closed": False}, ["declared open"], id="declared-open-but-closed"),
        pytest.param("SS", {"start": (0.0, 0.0, 15.0)}, ["multiple of 10 degrees", "15"], id="start-heading"),
    ],
)
def test_track_errors(tiles, kwargs, fragments):
    with pytest.raises(TrackError) as info:
        make_track(tiles, **kwargs)
    assert isinstance(info.value, ValueError)
    for fragment in fragments:
        assert fragment in str(info.value), (fragment, str(info.value))


def test_unknown_standard_track_lists_the_choices():
    with pytest.raises(TrackError, match="m1"):
        standard_track("m9")


def test_full_circle_is_a_closed_track():
    assert make_track("LLLL").closed and make_track("RRRR").closed


def _local_point(tile: str, u: float, w: float) -> tuple[float, float]:
    """Fractions ``(u, w)`` in ``[0, 1]`` -> a point of the tile type's (mirrored) local frame, walls included."""
    if tile == "S":
        return u, w - 0.5
    theta, r = u * math.pi / 2, 1.0 + w
    return r * math.sin(theta), 1.5 - r * math.cos(theta)


unit = st.floats(0.0, 1.0, allow_nan=False)
car = st.tuples(st.floats(0.0, 1.0, exclude_max=True), unit, unit, st.integers(-18, 17), st.integers(0, 4),
                st.integers(0, 8))


@settings(max_examples=50, deadline=None, derandomize=True, database=None)
@given(tiles=st.text(alphabet="SLR", min_size=1, max_size=10), start_deg=st.integers(-18, 17).map(lambda i: i * 10),
       cars=st.lists(car, min_size=1, max_size=24))
def test_step_invariants_on_random_tracks(tiles, start_deg, cars):
    try:
        track = make_track(tiles, start=(0.0, 0.0, start_deg))
    except TrackError as error:
        assume("overlap" not in str(error))
        raise
    ref = RefTrack(tiles, (0.0, 0.0, start_deg))
    rows, ks, actions = [], [], []
    for k_frac, u, w, hi, vi, a in cars:
        k = int(k_frac * len(tiles))
        rows.append([*ref.to_world(k, *_local_point(tiles[k], u, w)), hi * DEG10, vi / 10])
        ks.append(k)
        actions.append(a)
    state = torch.tensor(rows, dtype=torch.float64)
    out = TrackSim(track).step(state, torch.tensor(ks), torch.tensor(actions))
    for m, (new, k_new, finished, crashed) in enumerate(
        zip(out.state.tolist(), out.tile.tolist(), out.finished.tolist(), out.crashed.tolist())
    ):
        x, y, heading, speed = new
        assert 0.0 <= speed <= 0.4 and abs(speed * 10 - round(speed * 10)) < 1e-12
        assert -math.pi <= heading < math.pi and abs(heading / DEG10 - round(heading / DEG10)) < 1e-9
        assert k_new in (ks[m], ks[m] + 1)
        if not finished:
            assert inside(tiles[k_new], *ref.to_local(k_new, x, y)), (m, rows[m], new, k_new)
        if crashed:
            assert (x, y, speed, k_new) == (rows[m][0], rows[m][1], 0.0, ks[m])
        want = ref_step(ref, *rows[m], ks[m], actions[m])
        assert (crashed, finished, k_new) == (want.outcome == CRASH, want.finished, want.k), (m, rows[m], want)
