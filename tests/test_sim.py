"""Parity of the batched simulator (``ta_torch.sim``) with the SPEC reference vectors and the scalar reference."""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path

import pytest
import torch
from reference_sim import ADVANCE, CRASH, FINISH, Mismatch, RefTrack, beyond_exit, exit_coords, replay_trajectory
from reference_sim import option_step as ref_option_step
from reference_sim import step as ref_step

from ta_torch.sim import TrackSim, option_step
from ta_torch.track import STANDARD_TRACKS, TrackError, make_track, standard_track

sim_for = functools.cache(lambda tiles: TrackSim(make_track(tiles)))  # validating m4 takes a while
VECTORS = Path(__file__).resolve().parents[1].parent / "shared" / "vectors" / "transitions.json"
DEG10 = math.radians(10)
LATTICE_HEADINGS = {i * DEG10 for i in range(-18, 18)}
LATTICE_SPEEDS = {0.0, 0.1, 0.2, 0.3, 0.4}


def random_valid_tiles(seed: int = 7, length: int = 16) -> str:
    """A deterministic random tile string with every tile type that does not overlap itself."""
    gen = torch.Generator().manual_seed(seed)
    while True:
        tiles = "".join("SLR"[i] for i in torch.randint(0, 3, (length,), generator=gen).tolist())
        if "L" not in tiles or "R" not in tiles:
            continue
        try:
            make_track(tiles)
        except TrackError:
            continue
        return tiles


def _mix(gen: torch.Generator, n: int, p_first: float, first: torch.Tensor, second: torch.Tensor) -> torch.Tensor:
    return torch.where(torch.rand(n, generator=gen, dtype=torch.float64) < p_first, first, second)


def sample_local(tile: str, n: int, gen: torch.Generator) -> tuple[list[float], list[float], list[int]]:
    """Points inside a tile type's (mirrored) local frame, crowded near the exit edge and the walls, with
    exact boundary points among them, and the local tangent heading index at each point."""
    def u(lo: float, hi: float) -> torch.Tensor:
        return lo + (hi - lo) * torch.rand(n, generator=gen, dtype=torch.float64)

    side = torch.where(torch.rand(n, generator=gen) < 0.5, -1.0, 1.0).double()
    if tile == "S":
        lx = _mix(gen, n, 0.5, u(0.0, 1.0), u(0.6, 1.0))
        ly = _mix(gen, n, 0.5, u(-0.5, 0.5), side * _mix(gen, n, 0.5, u(0.35, 0.5), u(0.48, 0.5)))
        on_wall = torch.rand(n, generator=gen) < 0.05
        ly = torch.where(on_wall, side * 0.5, ly)
        on_exit = torch.rand(n, generator=gen) < 0.05
        lx = torch.where(on_exit, torch.ones_like(lx), lx)
        tangent = torch.zeros(n)
    else:
        theta = _mix(gen, n, 0.5, u(0.0, math.pi / 2), u(math.pi / 2 - 0.4, math.pi / 2))
        r = 1.5 + _mix(gen, n, 0.5, u(-0.5, 0.5), side * _mix(gen, n, 0.5, u(0.35, 0.5), u(0.48, 0.5)))
        lx, ly = r * torch.sin(theta), 1.5 - r * torch.cos(theta)
        tangent = torch.round(theta / DEG10)
    return lx.tolist(), ly.tolist(), tangent.long().tolist()


def sample_cars(track: RefTrack, n: int, gen: torch.Generator):
    """Cars on random tiles (the last one often, for finishes), near exits and walls, heading mostly along the
    track, on the heading and speed lattices. Returns ``(state (n, 4) float64, tile (n,), action (n,))``."""
    last = torch.full((n,), track.n_tiles - 1)
    tile = _mix(gen, n, 0.25, last, torch.randint(0, track.n_tiles, (n,), generator=gen)).long()
    noise = _mix(gen, n, 0.7, torch.randint(-4, 5, (n,), generator=gen), torch.randint(0, 36, (n,), generator=gen))
    speed = torch.randint(0, 5, (n,), generator=gen).tolist()
    action = torch.randint(0, 9, (n,), generator=gen)
    local = {t: sample_local(t, n, gen) for t in sorted(set(track.tiles))}
    rows = []
    for m, k in enumerate(tile.tolist()):
        frame = track.frames[k]
        lxs, lys, tangents = local[frame.tile]
        x, y = track.to_world(k, lxs[m], lys[m])
        mirror = -1 if frame.tile == "R" else 1
        hi = (frame.hi + mirror * tangents[m] + noise[m].item() + 18) % 36 - 18
        rows.append([x, y, hi * DEG10, speed[m] / 10])
    _aim_at_outer_corners(track, rows, tile, gen)
    return torch.tensor(rows, dtype=torch.float64), tile, action


def _aim_at_outer_corners(track: RefTrack, rows: list[list[float]], tile: torch.Tensor, gen: torch.Generator):
    """Move one car in ten to the end of a straight before a turn, fast along the turn's outer wall, so that
    some land past the exit edge but outside the turn (a crash the exit band alone would not catch)."""
    before_turn = [k for k in range(track.n_tiles - 1) if track.tiles[k] == "S" and track.tiles[k + 1] != "S"]
    if not before_turn:
        return
    n = len(rows)
    pick = torch.randperm(n, generator=gen)[: n // 10].tolist()
    which = torch.randint(0, len(before_turn), (len(pick),), generator=gen).tolist()
    lx = (0.7 + 0.3 * torch.rand(len(pick), generator=gen, dtype=torch.float64)).tolist()
    lateral = (0.44 + 0.06 * torch.rand(len(pick), generator=gen, dtype=torch.float64)).tolist()
    turn = torch.randint(-1, 2, (len(pick),), generator=gen).tolist()
    speed = torch.randint(2, 5, (len(pick),), generator=gen).tolist()
    for m, w, px, py, dh, v in zip(pick, which, lx, lateral, turn, speed):
        k = before_turn[w]
        outer = -1.0 if track.tiles[k + 1] == "L" else 1.0  # the outer wall of a left turn is on the right
        x, y = track.to_world(k, px, outer * py)
        hi = (track.frames[k].hi + dh + 18) % 36 - 18
        rows[m] = [x, y, hi * DEG10, v / 10]
        tile[m] = k


def check_against_reference(track: RefTrack, state, tile, action) -> dict[str, int]:
    """Step the batch with ``TrackSim`` and one by one with the reference; return the outcome counts."""
    sim = sim_for(track.tiles)
    got = sim.step(state, tile, action)
    counts = {ADVANCE: 0, CRASH: 0, FINISH: 0, "crash_past_exit": 0}
    new_state, new_tile = got.state.tolist(), got.tile.tolist()
    flags = zip(got.crashed.tolist(), got.advanced.tolist(), got.finished.tolist())
    for m, (s, k, a, flag) in enumerate(zip(state.tolist(), tile.tolist(), action.tolist(), flags)):
        want = ref_step(track, *s, k, a)
        assert _close(new_state[m], want[:4], 1e-9) and new_tile[m] == want.k, (m, s, k, a, new_state[m], want)
        assert flag == (want.outcome == CRASH, want.outcome == ADVANCE, want.finished), (m, s, k, a, flag, want)
        counts[want.outcome] = counts.get(want.outcome, 0) + 1
        counts["crash_past_exit"] += want.outcome == CRASH and _lands_past_exit(track, s, k, a)
    return counts


def _lands_past_exit(track: RefTrack, s: list[float], k: int, a: int) -> bool:
    """Would the attempted move of a car end beyond its tile's exit edge (whatever is there)?"""
    speed = min(max(round(s[3] * 10) + a % 3 - 1, 0), 4) / 10
    heading = s[2] + (a // 3 - 1) * DEG10
    lx, ly = track.to_local(k, s[0] + speed * math.cos(heading), s[1] + speed * math.sin(heading))
    return beyond_exit(*exit_coords(track.tiles[k], lx, ly))


def _close(a, b, tol: float) -> bool:
    return all(abs(p - q) <= tol for p, q in zip(a, b))


def test_reference_vectors():
    if not VECTORS.is_file():
        pytest.skip(f"SPEC reference vectors not found at {VECTORS} (clone shared/ beside the repo)")
    data = json.loads(VECTORS.read_text())["tracks"]
    total = 0
    for name, entry in data.items():
        assert entry["tiles"] == STANDARD_TRACKS[name]
        rows = entry["transitions"]
        inputs = torch.tensor([r[0] for r in rows], dtype=torch.float64)
        want = torch.tensor([[float(v) for v in r[1]] for r in rows], dtype=torch.float64)
        got = sim_for(entry["tiles"]).step(inputs[:, :4], inputs[:, 4].long(), inputs[:, 5].long())
        torch.testing.assert_close(got.state[:, :2], want[:, :2], atol=1e-6, rtol=0)
        torch.testing.assert_close(got.state[:, 2:], want[:, 2:4], atol=1e-9, rtol=0)
        assert torch.equal(got.tile, want[:, 4].long()), name
        assert torch.equal(got.finished, want[:, 5].bool()), name
        total += len(rows)
    assert total == 6000


@pytest.mark.parametrize("tiles", [*STANDARD_TRACKS.values(), random_valid_tiles()],
                         ids=[*STANDARD_TRACKS, "random"])
def test_random_transitions_match_reference(tiles):
    track = RefTrack(tiles)
    gen = torch.Generator().manual_seed(len(tiles))
    counts = check_against_reference(track, *sample_cars(track, 6000, gen))
    assert counts[CRASH] > 0 and counts[ADVANCE] > 0 and counts[FINISH] > 0, counts
    assert counts["crash_past_exit"] > 0, counts  # past an exit edge into a point outside the next tile


def test_start_state_matches_reference():
    for name in STANDARD_TRACKS:
        state, tile = sim_for(STANDARD_TRACKS[name]).start(3)
        assert _close(state[0].tolist(), RefTrack(STANDARD_TRACKS[name]).start_state(), 1e-12)
        assert tile.tolist() == [0, 0, 0]


def sample_option_states(tile: str, n: int, gen: torch.Generator) -> torch.Tensor:
    lx, ly, tangent = sample_local(tile, n, gen)
    noise = torch.randint(-5, 6, (n,), generator=gen)
    hi = (torch.tensor(tangent) + noise + 18) % 36 - 18
    speed = torch.randint(0, 5, (n,), generator=gen) / 10
    return torch.stack([torch.tensor(lx), torch.tensor(ly), hi.double() * DEG10, speed.double()], dim=1)


@pytest.mark.parametrize("tile", ["S", "L"])
def test_option_step_matches_reference(tile):
    gen = torch.Generator().manual_seed(11)
    state = sample_option_states(tile, 5000, gen)
    action = torch.randint(0, 9, (5000,), generator=gen)
    got = option_step(state, action, is_turn=tile == "L")
    n_terminated = n_crashed = 0
    rows, exits = got.state.tolist(), got.exit.tolist()
    flags = zip(got.terminated.tolist(), got.crashed.tolist())
    for m, (s, a, flag) in enumerate(zip(state.tolist(), action.tolist(), flags)):
        want = ref_option_step(tile, *s, a)
        assert _close(rows[m], want[:4], 1e-9), (m, s, a, rows[m], want)
        assert flag == (want.terminated, want.crashed), (m, s, a, flag, want)
        if want.terminated:
            assert _close(exits[m], [want.ex, want.ey], 1e-9)
            assert want.ex > 0 and abs(want.ey) <= 0.5 + 1e-9
        n_terminated += want.terminated
        n_crashed += want.crashed
    assert n_terminated > 0 and n_crashed > 0


def test_option_band_past_exit_is_drivable():
    # Straight: from (0.9, 0.45) heading 0 at 0.3 the car lands at (1.2, 0.45), in the band past the exit.
    state = torch.tensor([[0.9, 0.45, 0.0, 0.3], [0.9, 0.45, 0.0, 0.3]], dtype=torch.float64)
    got = option_step(state, torch.tensor([4, 5]), is_turn=False)
    assert got.terminated.tolist() == [True, True] and not got.crashed.any()
    torch.testing.assert_close(got.exit[0], torch.tensor([0.2, 0.45], dtype=torch.float64))
    # Left turn: near the exit edge heading +90 deg; one lane over the outer wall crashes.
    state = torch.tensor([[1.5, 1.4, math.pi / 2, 0.2], [1.95, 1.3, 0.0, 0.3]], dtype=torch.float64)
    got = option_step(state, torch.tensor([4, 4]), is_turn=True)
    assert got.terminated.tolist() == [True, False] and got.crashed.tolist() == [False, True]


def test_headings_and_speeds_stay_on_lattice():
    sim = sim_for(STANDARD_TRACKS["m4"])
    gen = torch.Generator().manual_seed(3)
    state, tile, _ = sample_cars(RefTrack(STANDARD_TRACKS["m4"]), 2000, gen)
    start, start_tile = sim.start(len(tile))
    for _ in range(60):
        out = sim.step(state, tile, torch.randint(0, 9, tile.shape, generator=gen))
        heading, speed = out.state[:, 2], out.state[:, 3]
        assert bool(((heading >= -math.pi) & (heading < math.pi)).all())
        assert set(heading.tolist()) <= LATTICE_HEADINGS
        assert set(speed.tolist()) <= LATTICE_SPEEDS
        done = out.finished[:, None]
        state = torch.where(done, start, out.state)
        tile = torch.where(out.finished, start_tile, out.tile)


def drive(tiles: str, actions: list[int]) -> dict:
    """A trajectory in the SPEC section 6 format from ``TrackSim``, stopping early if the car finishes."""
    sim = sim_for(tiles)
    state, tile = sim.start(1)
    states, taken, finished = [[*state[0].tolist(), 0]], [], False
    for a in actions:
        out = sim.step(state, tile, torch.tensor([a]))
        state, tile, finished = out.state, out.tile, bool(out.finished[0])
        states.append([*state[0].tolist(), int(tile[0])])
        taken.append(a)
        if finished:
            break
    return {"track": tiles, "policy": "flat", "states": states, "actions": taken, "finished": finished,
            "steps": len(taken)}


def test_replay_accepts_simulator_trajectories_and_finds_the_first_mismatch():
    lap = drive("SSS", [5] * 4 + [4] * 20)  # speed up to 0.4, then straight through the finish line
    # x: 0.05, 0.15, 0.35, 0.65, 1.05, then 0.4 a step until 3.05 crosses the exit of tile 2.
    assert lap["finished"] and lap["steps"] == 9 and lap["states"][-1][4] == 2 and replay_trajectory(lap) is None
    gen = torch.Generator().manual_seed(9)
    wander = drive(STANDARD_TRACKS["m2"], torch.randint(0, 9, (300,), generator=gen).tolist())
    assert not wander["finished"] and replay_trajectory(wander) is None

    def corrupt(trajectory: dict, **changes) -> dict:
        return {**trajectory, "states": [list(s) for s in trajectory["states"]], **changes}

    bad = corrupt(wander)
    bad["states"][120][0] += 1e-3
    assert replay_trajectory(bad).step == 119
    bad = corrupt(lap)
    bad["states"][7][4] = 1
    assert replay_trajectory(bad).step == 6
    unfinished = replay_trajectory(corrupt(lap, finished=False))
    assert isinstance(unfinished, Mismatch) and unfinished.step == 8 and "finished" in unfinished.reason
    assert replay_trajectory(corrupt(lap, steps=11)).step == -1
    assert replay_trajectory(corrupt(lap, actions=lap["actions"][:-1])).step == -1
    late = corrupt(lap)
    late["states"][0][0] = 0.0
    assert replay_trajectory(late).step == 0
    # A trajectory that goes on after crossing the finish line.
    longer = drive("SSS", [5] * 4 + [4] * 20)
    longer["actions"].append(4)
    longer["states"].append(longer["states"][-1])
    longer["steps"] += 1
    assert replay_trajectory(longer).step == 8


@pytest.mark.slow
def test_compiled_step_matches_eager():
    track = RefTrack(STANDARD_TRACKS["m4"])
    state, tile, action = sample_cars(track, 4096, torch.Generator().manual_seed(5))
    eager = sim_for(STANDARD_TRACKS["m4"]).step(state, tile, action)
    compiled = TrackSim(standard_track("m4"), compile=True).step(state, tile, action)
    for name, want, got in zip(eager._fields, eager, compiled):
        if want.dtype.is_floating_point:
            torch.testing.assert_close(got, want, atol=1e-12, rtol=0, msg=name)
        else:
            assert torch.equal(got, want), name


def test_wrap_index_wraps_every_integer_into_one_turn():
    """``wrap_index`` maps each integer heading index to the one in ``[-18, 18)`` that is congruent modulo 36."""
    from ta_torch.sim import wrap_index

    index = torch.arange(-200, 200, dtype=torch.float64)
    got = wrap_index(index)
    assert bool(((got >= -18) & (got < 18)).all()) and bool((torch.remainder(got - index, 36) == 0).all())
