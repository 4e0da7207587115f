"""The random track generator (``random_tracks.random_tiles``): every track it draws passes ``make_track``, the cell
cover it checks overlaps with never misses one, laps exist for even lengths from four, the tiles mix like m1-m4's."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import ta_torch.random_tracks as random_module
from ta_torch.random_tracks import closes, first_cover_overlap, lap_exists, random_tiles, random_track
from ta_torch.track import STANDARD_TRACKS, TrackError, make_track


@settings(max_examples=30, deadline=None, derandomize=True, database=None)
@given(n=st.integers(1, 60), seed=st.integers(-10**6, 10**6), closed=st.sampled_from([None, False, True]))
def test_random_tracks_pass_the_same_validation_as_hand_written_ones(n, seed, closed):
    if closed and not lap_exists(n):
        with pytest.raises(TrackError, match=f"track.closed=true: no closed track has {n} tiles"):
            random_tiles(n, seed, closed)
        return
    tiles = random_tiles(n, seed, closed)
    assert len(tiles) == n and set(tiles) <= set("SLR")  # n_tiles is honoured
    track = make_track(tiles, closed=closed)  # raises on an overlap, or on a lap that does not close
    assert closed is None or track.closed is closed
    assert random_tiles(n, seed, closed) == tiles  # the same seed gives the same track
    assert first_cover_overlap(tiles) is None


@settings(max_examples=60, deadline=None, derandomize=True, database=None)
@given(tiles=st.text(alphabet="SLR", min_size=2, max_size=14))
def test_the_cell_cover_never_misses_an_overlap(tiles):
    """The generator's fast check is complete: whatever ``make_track`` calls an overlap, the cover calls one too."""
    try:
        make_track(tiles)
    except TrackError as error:
        if "overlap" in str(error):
            assert first_cover_overlap(tiles) is not None
        return
    assert first_cover_overlap(tiles) is None or "L" in tiles or "R" in tiles  # straights' covers are exact


def test_the_cell_cover_accepts_the_standard_tracks():
    assert all(first_cover_overlap(tiles) is None for tiles in STANDARD_TRACKS.values())
    assert first_cover_overlap("LLLLL") == (0, 4)


def test_laps_exist_for_even_lengths_from_four():
    table = random_module.closing_table(100)  # exact at the start pose for every length up to 100
    closing = [n for n in range(1, 101) if random_module.closing_weight(table, (0, 0, 0), n) > 0]
    assert closing == list(range(4, 101, 2))
    assert [n for n in range(1, 13) if lap_exists(n)] == [4, 6, 8, 10, 12]


def test_random_tracks_mix_tiles_like_the_standard_tracks():
    """About three straights in four (m1-m4: 83 of 100), both turn directions, laps and courses under closed=None,
    and tracks of different lengths are not prefixes of each other."""
    courses = "".join(random_tiles(40, seed, False) for seed in range(20))
    laps = "".join(random_tiles(40, seed, True) for seed in range(20))
    for tiles in (courses, laps):
        assert 0.6 <= tiles.count("S") / len(tiles) <= 0.9 and tiles.count("L") > 20 and tiles.count("R") > 20
    kinds = {closes(random_tiles(24, seed)) for seed in range(10)}
    assert kinds == {True, False}
    assert all(not random_tiles(40, seed, False).startswith(random_tiles(20, seed, False)) for seed in range(5))
    assert random_track(12, 3).name == "random_12_3" and random_track(12, 3).tiles == random_tiles(12, 3)


@pytest.mark.parametrize(("args", "match"), [
    ((0, 1), r"track\.n_tiles must be a whole number from 1 to 400; got 0"),
    ((401, 1), r"track\.n_tiles must be a whole number from 1 to 400; got 401"),
    (("40", 1), r"track\.n_tiles must be a whole number from 1 to 400; got '40'"),
    ((True, 1), r"track\.n_tiles must be a whole number"),
    ((40, 1.5), r"track\.seed must be a whole number; got 1\.5"),
    ((40, 1, "yes"), r"track\.closed must be true, false or null; got 'yes'"),
    ((13, 1, True), r"no closed track has 13 tiles \(a lap has an even number of tiles, 4 or more\)"),
])
def test_random_track_arguments_are_checked(args, match):
    with pytest.raises(TrackError, match=match):
        random_tiles(*args)


def test_a_lap_the_generator_cannot_draw_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(random_module, "draw_tiles", lambda *a, **k: None)  # every attempt gets stuck
    with pytest.raises(TrackError, match=r"could not draw a closed track of 40 tiles without overlaps in 50 attempts "
                                         r"\(track\.seed=7\); try another track\.seed"):
        random_tiles(40, 7, True)


def test_a_string_make_track_refuses_is_redrawn(monkeypatch):
    """The final validation is make_track's: a draw it refuses is never returned (here: every first draw)."""
    real, calls = random_module.draw_tiles, []

    def first_draw_overlaps(*args, **kwargs):
        calls.append(1)
        return "LLLLL" if len(calls) == 1 else real(*args, **kwargs)

    monkeypatch.setattr(random_module, "draw_tiles", first_draw_overlaps)
    tiles = random_tiles(5, 3, False)
    assert len(calls) == 2 and tiles != "LLLLL" and make_track(tiles)


# sha256 (first 16 hex digits) of tracks drawn before the closing table had its radius cap and its segments: the
# tracks of up to 100 tiles (the transfer benchmark's, the tuning set's) stay those
PINNED = {(100, 7, True): "0ea3fea9f924bc0d", (100, 3, False): "451dfb1a1f218c4c", (90, 1, None): "e4a74f76aedbd6ea",
          (60, 2, True): "efc02948c2687e71", (41, 0, None): "d82ee20f942ece26", (24, 1, True): "09b8cd81948f7696"}


@pytest.mark.parametrize("key", sorted(PINNED, key=str))
def test_tracks_of_up_to_100_tiles_are_unchanged(key):
    assert hashlib.sha256(random_tiles(*key).encode()).hexdigest()[:16] == PINNED[key]


def test_the_closing_radius_cap_binds_only_beyond_100_tiles():
    cap = random_module.CLOSING_MAX_RADIUS
    for n in (4, 51, 99, 100):
        table, half = random_module.ClosingTable(n), -(-n // 2)
        assert [table.radius(r) for r in range(n + 1)] == [3 * min(r, 2 * half - r) for r in range(n + 1)]
        assert max(table.radius(r) for r in range(n + 1)) <= cap
    long = random_module.ClosingTable(120)
    assert max(long.radius(r) for r in range(121)) == cap == 150 and long.radius(60) == cap and long.radius(117) == 9
    assert random_module.closing_weight(long, (0, 0, 0), 120) > 0 and lap_exists(120) and not lap_exists(119)


def test_closing_arrays_read_in_any_order_are_those_read_in_order():
    """Only every CLOSING_SEGMENT-th array is kept; a segment recomputed on demand (the draw reads downwards and backs
    up across segment ends) gives the same floats as a sequential read."""
    n = 2 * random_module.CLOSING_SEGMENT + 5
    ordered = [random_module.ClosingTable(n)[r].copy() for r in range(n + 1)]
    table = random_module.ClosingTable(n)
    order = list(range(n, -1, -1)) + [21, 19, 20, 41, 39, 0, n, 1]
    for r in order:
        assert np.array_equal(table[r], ordered[r])
    with pytest.raises(IndexError):
        table[n + 1]


@pytest.mark.slow
@pytest.mark.parametrize(("n", "seed", "closed"), [(400, 2, True), (400, 1, False), (200, 2, True)])
def test_tracks_of_up_to_400_tiles_are_drawn_and_laps_close(n, seed, closed):
    """The draw's budget (20 n + 100 tiles laid) still finds long tracks; about 5 s for the 400-tile lap."""
    tiles = random_tiles(n, seed, closed)
    assert len(tiles) == n and closes(tiles) is closed and first_cover_overlap(tiles) is None
    assert make_track(tiles, closed=closed).closed is closed
    assert 0.6 <= tiles.count("S") / n <= 0.9
