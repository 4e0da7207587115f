"""Tracks (SPEC section 2): the standard tracks, validation errors, step invariants on random tile strings, and the
overlap check against a torch reference (the random track generator: ``test_random_tracks.py``)."""

from __future__ import annotations

import functools
import math

import pytest
import torch
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from reference_sim import CRASH, RefTrack, inside
from reference_sim import step as ref_step

import ta_torch.track as track_module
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


def _first_overlap_reference(tiles: str) -> tuple[int, int, tuple[float, float]] | None:
    """The overlap check as it was written in torch (one pair at a time), the reference for the numpy one."""
    entries, _ = track_module.lay_tiles(tiles, track_module.Pose(0.0, 0.0, 0.0))
    samples = {t: torch.from_numpy(track_module.sample_interior(t)) for t in set(tiles)}
    table = track_module.Track(tiles, entries[0], False, tuple(entries), entries[0], "").tile_table()
    boxes = []
    for t, pose in zip(tiles, entries, strict=True):
        pts = samples[t]
        c, s = round(math.cos(pose.heading)), round(math.sin(pose.heading))
        world = torch.stack([pose.x + c * pts[:, 0] - s * pts[:, 1], pose.y + s * pts[:, 0] + c * pts[:, 1]], 1)
        boxes.append((world, world.min(0).values, world.max(0).values))
    for j in range(len(tiles)):
        wj, lo_j, hi_j = boxes[j]
        for i in range(j):
            _, lo_i, hi_i = boxes[i]
            if (lo_j > hi_i + 2.0).any() or (lo_i > hi_j + 2.0).any():
                continue
            ox, oy, c, s, m, turn = (float(row[i]) for row in table[:6])
            dx, dy = wj[:, 0] - ox, wj[:, 1] - oy
            lx, ly = c * dx + s * dy, m * (-s * dx + c * dy)
            if turn:
                r2 = lx**2 + (ly - 1.5) ** 2
                hit = (lx > 0) & (ly < 1.5) & (r2 > 1.0) & (r2 < 4.0)
            else:
                hit = (lx > 0) & (lx < 1) & (ly.abs() < 0.5)
            if hit.any():
                p = wj[hit.nonzero()[0, 0]]
                return i, j, (round(p[0].item(), 3), round(p[1].item(), 3))
    return None


@settings(max_examples=40, deadline=None, derandomize=True, database=None)
@given(tiles=st.text(alphabet="SLR", min_size=2, max_size=30))
def test_overlap_check_matches_the_torch_reference(tiles):
    entries, _ = track_module.lay_tiles(tiles, track_module.Pose(0.0, 0.0, 0.0))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the reference's many tiny torch ops crawl with a contended thread pool
    try:
        assert track_module.first_overlap(tiles, entries) == _first_overlap_reference(tiles)
    finally:
        torch.set_num_threads(threads)
