"""Homomorphisms: tile frames, the right turn as a mirrored left turn, action and goal-cell recoding."""

from __future__ import annotations

import math

import torch
from libraries import random_library

from ta_torch.domain import TrackDomain
from ta_torch.evaluate import FlatController
from ta_torch.executor import OptionExecutor
from ta_torch.frames import TrackFrames, recode_action
from ta_torch.learners.actions import greedy
from ta_torch.options import OptionLibrary
from ta_torch.partition import Partition
from ta_torch.sim import HEADING_STEP, STRAIGHT_ON, TrackSim
from ta_torch.track import make_track


def test_recode_action_swaps_heading_sign_and_is_an_involution():
    a = torch.arange(9)
    mirrored = recode_action(a, torch.full((9,), -1.0))
    assert mirrored.tolist() == [6, 7, 8, 3, 4, 5, 0, 1, 2]
    assert torch.equal(recode_action(mirrored, torch.full((9,), -1.0)), a)
    assert torch.equal(recode_action(a, torch.ones(9)), a)


def test_local_world_round_trip_on_every_tile():
    track = make_track("SLSRRSLL", closed=None)
    frames = TrackFrames(track)
    g = torch.Generator().manual_seed(0)
    n = 500
    tile = torch.randint(0, track.n_tiles, (n,), generator=g)
    local = torch.stack([torch.rand(n, generator=g, dtype=torch.float64) * 2,
                         torch.rand(n, generator=g, dtype=torch.float64) * 2 - 0.5,
                         torch.randint(-18, 18, (n,), generator=g).double() * HEADING_STEP,
                         torch.randint(0, 5, (n,), generator=g).double() / 10], 1)
    back = frames.to_local(frames.to_world(local, tile), tile)
    assert torch.allclose(back, local, atol=1e-9)


def test_right_turn_entry_frame_is_mirrored():
    track = make_track("R")
    frames = TrackFrames(track)
    # a point 0.3 m to the right of the entry centre, heading 20 degrees to the right
    world = torch.tensor([[0.1, -0.3, -math.radians(20), 0.2]], dtype=torch.float64)
    local = frames.to_local(world, torch.zeros(1, dtype=torch.long))
    assert torch.allclose(local, torch.tensor([[0.1, 0.3, math.radians(20), 0.2]], dtype=torch.float64))


def _drive(tiles: str, library: OptionLibrary, goal: int, steps: int):
    track = make_track(tiles)
    sim = TrackSim(track)
    executor = OptionExecutor(library, TrackFrames(track))
    state, tile = sim.start(1)
    states, actions = [state[0].clone()], []
    for _ in range(steps):
        action = executor.act(state, tile, torch.tensor([goal]))
        out = sim.step(state, tile, action)
        state, tile = out.state, out.tile
        states.append(state[0].clone())
        actions.append(int(action[0]))
        if bool(out.advanced[0] | out.finished[0]):
            break
    return torch.stack(states), actions


def test_right_turn_with_mirrored_left_policy_follows_the_mirrored_path():
    library = random_library(Partition(2, 3, 1))
    for goal in range(library.n_goals):
        left, left_actions = _drive("L", library, goal, 60)
        right, right_actions = _drive("R", library, goal, 60)
        assert len(left) == len(right) > 2
        mirror = torch.tensor([1.0, -1.0, -1.0, 1.0], dtype=torch.float64)
        expected = left * mirror
        expected[:, 2] = torch.remainder(expected[:, 2] + math.pi, 2 * math.pi) - math.pi  # -(-pi) wraps to -pi
        assert torch.allclose(right, expected, atol=1e-9)
        assert right_actions == recode_action(torch.tensor(left_actions), -torch.ones(len(left_actions))).tolist()


def test_goal_cells_of_mirrored_states_are_mirrored_cells():
    partition = Partition(5, 5, 4)
    g = torch.Generator().manual_seed(1)
    ey = torch.rand(1000, generator=g, dtype=torch.float64) - 0.5
    h = torch.randint(-8, 9, (1000,), generator=g).double() * HEADING_STEP
    v = torch.randint(1, 5, (1000,), generator=g).double() / 10
    b = partition.blocks(partition.cell(ey, h, v))  # the mirror image: u and h blocks reversed, v kept
    mirrored = ((partition.n_u - 1 - b[:, 0]) * partition.n_h + (partition.n_h - 1 - b[:, 1])) * partition.n_v + b[:, 2]
    assert torch.equal(partition.cell(-ey, -h, v), mirrored)


def test_partition_blocks_cover_the_termination_set():
    partition = Partition(5, 5, 4)
    ey = torch.tensor([-0.6, -0.5, -0.3, 0.0, 0.49, 0.5, 0.7], dtype=torch.float64)
    cells = partition.cell(ey, torch.zeros(7, dtype=torch.float64), torch.full((7,), 0.4, dtype=torch.float64))
    bu = partition.blocks(cells)[:, 0].tolist()
    assert bu == [0, 0, 1, 2, 4, 4, 4]  # u is clamped to [-0.5, 0.5]
    v = torch.tensor([0.1, 0.2, 0.3, 0.4], dtype=torch.float64)
    assert partition.blocks(partition.cell(torch.zeros(4), torch.zeros(4), v))[:, 2].tolist() == [0, 1, 2, 3]
    h = torch.tensor([-80, -50, -20, 0, 20, 50, 80], dtype=torch.float64) * math.pi / 180
    assert partition.blocks(partition.cell(torch.zeros(7), h, torch.full((7,), 0.1)))[:, 1].tolist() == [
        0, 1, 1, 2, 3, 3, 4]


def test_a_stopped_car_never_speeds_up_straight_into_a_wall():
    """A stopped car facing a wall that speeds up straight on crashes back into the same state (a self-loop): the
    flat policy and every option exclude it the way they exclude standing still (action ties would otherwise pick
    it: the tie-break prefers speeding up straight on)."""
    track = make_track("SSS")
    sim = TrackSim(track)
    state = torch.tensor([[0.5, 0.45, math.pi / 2, 0.0], [0.5, 0.0, 0.0, 0.0]], dtype=torch.float64)
    tile = torch.zeros(2, dtype=torch.long)
    assert sim.crash_ahead(state, tile).tolist() == [True, False]
    assert sim.crash_ahead(state + torch.tensor([0.0, 0.0, 0.0, 0.1], dtype=torch.float64), tile) is None
    assert greedy(torch.zeros(2, 9), state[:, 3]).tolist() == [STRAIGHT_ON, STRAIGHT_ON]  # without the check
    assert greedy(torch.zeros(2, 9), state[:, 3], sim.crash_ahead(state, tile)).tolist() == [2, STRAIGHT_ON]
    library = random_library(Partition(1, 1, 1))
    for opts in library.sets.values():
        opts.policy.succ.values.zero_()  # every successor value equal: every action ties
    executor = OptionExecutor(library, TrackFrames(track))
    assert executor.act(state, tile, torch.zeros(2, dtype=torch.long)).tolist() == [2, STRAIGHT_ON]
    domain = TrackDomain(track, library.spacing)
    flat = FlatController(domain, torch.zeros(1, domain.n_nodes, 9))
    assert flat.act(state, tile).tolist() == [2, STRAIGHT_ON]
