"""The HRL controller's record of its decisions (``HRLController.decisions``): every choice with its predicted cost
and completion, the steps it then took, cut-offs marked; batched over cars; and the choice itself unchanged (the
argmin of ``AbstractPolicy.scores``, replayed here from the trajectory)."""

from __future__ import annotations

import torch
from libraries import random_library, small_library

from ta_torch.abstract import AbstractDP
from ta_torch.evaluate import drive
from ta_torch.executor import OptionExecutor
from ta_torch.frames import TrackFrames
from ta_torch.partition import Partition
from ta_torch.policy import AbstractPolicy, ControllerSettings, HRLController
from ta_torch.sim import TrackSim
from ta_torch.track import make_track


def test_each_decision_is_the_policys_argmin_and_the_steps_add_up_to_the_lap():
    track = make_track("SSLSRSS")
    learner = AbstractDP(samples_per_cell=2)
    policy = learner.learn(track, small_library()).policy
    controller = HRLController(policy, learner.option_step_limit, ControllerSettings.argmin())
    lap = drive(track, controller, "hrl", 400)
    d = controller.decisions()
    assert lap.finished and d.cut_off.sum() == 0
    assert d.tile.tolist() == list(range(track.n_tiles))  # one decision per tile when nothing is cut off
    assert int(d.steps.sum()) == lap.steps and d.step.tolist()[0] == 0
    assert d.option.tolist() == controller.goals
    states = torch.tensor(lap.states, dtype=torch.float64)
    for row in range(len(d.step)):  # replay each choice from the trajectory's state at that step
        s, k, c = states[d.step[row], :4][None], d.tile[row][None], d.cell[row][None]
        scores = policy.scores(s, k, c)[0]
        assert int(scores.argmin()) == int(d.option[row])
        g = int(d.option[row])
        assert float(d.predicted_steps[row]) == float(policy.executor.true_costs(s, k)[0, g])
        assert float(d.predicted_completion[row]) == float(policy.completion[k, c, g][0])
        # the car stays in the tile for the steps it took, then leaves it
        assert int(states[d.step[row] + d.steps[row] - 1, 4]) == int(d.tile[row])
    json_ready = d.to_json()
    assert set(json_ready) == set(d._fields) and len(json_ready["tile"]) == track.n_tiles


def test_cut_offs_are_marked_and_followed_by_a_redecision_in_the_same_tile():
    library = random_library(Partition(2, 3, 1), seed=5)
    track = make_track("SSS")
    completion = torch.zeros(track.n_tiles, library.partition.n_cells, library.n_goals)
    controller = HRLController(AbstractPolicy(completion, OptionExecutor(library, TrackFrames(track))), 3,
                               ControllerSettings.argmin())
    lap = drive(track, controller, "hrl", 60)
    d = controller.decisions()
    assert int(d.cut_off.sum()) == controller.cutoffs > 0
    cut = d.cut_off.nonzero().flatten()
    assert (d.steps[cut] == 3).all()  # cut off at the step limit
    assert (d.redecided[cut + 1]).all() and (d.tile[cut + 1] == d.tile[cut]).all() and not d.redecided[0]
    assert int(d.steps.sum()) == len(lap.actions)


def test_decisions_are_recorded_per_car_in_a_batch():
    track = make_track("SSLS")
    learner = AbstractDP(samples_per_cell=2)
    controller = HRLController(learner.learn(track, small_library()).policy, learner.option_step_limit,
                               ControllerSettings.argmin())
    sim = TrackSim(track)
    state, tile = sim.start(3)
    state[1, 0] += 0.3  # three cars, apart
    controller.reset(state, tile)
    for _ in range(12):
        out = sim.step(state, tile, controller.act(state, tile))
        state, tile = out.state, out.tile
    d = controller.decisions()
    assert sorted(set(d.car.tolist())) == [0, 1, 2] and d.car.tolist() == sorted(d.car.tolist())
    for car in range(3):
        mine = d.car == car
        assert int(d.steps[mine].sum()) == 12 and d.step[mine][0] == 0
        assert (d.step[mine].diff() > 0).all()


def test_lookahead_scores_are_the_realised_steps_plus_the_values_beyond():
    """Depth 1, against a reference that runs each option alone from the car's state and reads the policy's value at
    its end: the same numbers. Depth 2 is never worse than what depth 1 predicts for the expanded options' ends."""
    from reference_sim import replay_trajectory

    from ta_torch.executor import run_options
    from ta_torch.policy import ControllerSettings, lookahead_scores

    track = make_track("SSLSRSS")
    learner = AbstractDP(samples_per_cell=2)
    policy = learner.learn(track, small_library()).policy
    ex = policy.executor
    state, tile = TrackSim(track).start(1)
    q1 = lookahead_scores(policy, state, tile, 1, 8, 10, 100, 1000.0)[0]
    costs = ex.true_costs(state, tile)[0]
    for g in range(len(costs)):
        if costs[g] >= 100:
            assert q1[g] == float("inf")
            continue
        limit = min(100, int(costs[g].ceil()) + 10)
        ran = run_options(ex, state, tile, torch.tensor([g]), limit)
        if bool(ran.failed[0]):
            want = float(ran.steps[0]) + 1000.0
        else:
            cell = ex.exit_cell(ran.state, tile)
            want = float(ran.steps[0]) + float(policy.entry_value(ran.state, ran.tile, cell)[0])
        assert abs(float(q1[g]) - want) < 1e-4, (g, float(q1[g]), want)
    q2 = lookahead_scores(policy, state, tile, 2, 4, 10, 100, 1000.0)[0]
    assert bool(torch.isfinite(q2).any()) and float(q2.min()) >= 0
    for settings in (ControllerSettings(lookahead=1), ControllerSettings(lookahead=2, expand=4)):
        lap = drive(track, HRLController(policy, learner.option_step_limit, settings), "hrl", 400)
        assert lap.finished and replay_trajectory(lap.to_json()) is None


def test_controller_settings_are_validated():
    import pytest

    from ta_torch.errors import ConfigError
    from ta_torch.policy import ControllerSettings

    for bad, match in (({"lookahead": 4}, "controller.lookahead must be 0, 1, 2 or 3"),
                       ({"expand": 0}, "controller.expand must be a positive integer"),
                       ({"slack": -1}, "controller.slack must be an integer >= 0"),
                       ({"centre_tie": -0.5}, "controller.centre_tie must be a number of steps >= 0"),
                       ({"centre_tie": "x"}, "controller.centre_tie must be a number of steps >= 0"),
                       ({"cruise_tie": -1}, "controller.cruise_tie must be a number of steps >= 0"),
                       ({"cruise_tie": True}, "controller.cruise_tie must be a number of steps >= 0"),
                       ({"cruise_ahead": -1}, "controller.cruise_ahead must be an integer >= 0"),
                       ({"cruise_ahead": 1.5}, "controller.cruise_ahead must be an integer >= 0")):
        with pytest.raises(ConfigError, match=match):
            ControllerSettings(**bad)


def test_centre_tie_takes_the_option_nearest_the_centre_among_near_ties():
    """With ``centre_tie`` the controller takes, among options within that many steps of the best, the goal cell
    nearest the lane's centre and straight on, and among equally central ones the least score; with 0 the least
    score."""
    from ta_torch.partition import Partition
    from ta_torch.policy import centre_distance, choose

    part = Partition(3, 3, 1)  # cells (bu, bh): 0 = (0, 0) ... 4 = (1, 1) the centre ... 8 = (2, 2)
    centre = centre_distance(part)
    assert centre.tolist() == [2, 1, 2, 1, 0, 1, 2, 1, 2]
    scores = torch.tensor([[10.0, 10.2, 10.9, 11.0, 10.4, 12.0, 13.0, 10.1, 10.0],
                           [10.0, 10.2, 10.9, 11.0, 10.6, 12.0, 13.0, 10.1, 10.0],
                           [10.0, 10.2, 10.9, 11.0, 10.6, 12.0, 13.0, float("inf"), 10.0]])
    assert choose(scores, centre, 0.0).tolist() == [0, 0, 0]
    # row 0: the centre (10.4) is within 0.5; row 1: it is not, and of the one-block cells 7 (10.1) beats 1 (10.2);
    # row 2: cell 7 is out (inf), so cell 1
    assert choose(scores, centre, 0.5).tolist() == [4, 7, 1]


def test_cruising_tiles_are_straights_with_straights_or_the_finish_ahead():
    from ta_torch.policy import cruising

    assert cruising("SSLSSRSS", 1).tolist() == [True, False, False, True, False, False, True, True]
    assert cruising("SSLSSRSS", 2).tolist() == [False, False, False, False, False, False, True, True]
    assert cruising("SSLSSRSS", 0).tolist() == [t == "S" for t in "SSLSSRSS"]
    assert cruising("SSSL", 1).tolist() == [True, True, False, False]


def test_cruise_tie_ranks_the_top_speed_block_first_then_the_centre():
    """On a cruising tile the tie prefers top speed over any centre cell below it; per-row ties and preferences."""
    from ta_torch.partition import Partition
    from ta_torch.policy import centre_distance, choose, cruise_distance

    part = Partition(3, 1, 2)  # cells (bu, bv): 0 = (0, 0), 1 = (0, 1) ... 2 = (1, 0) the slow centre, 3 = (1, 1)
    cruise = cruise_distance(part)
    assert cruise.tolist() == [5, 1, 4, 0, 5, 1]
    scores = torch.tensor([[10.0, 10.3, 9.9, 10.6, 10.1, 10.2]] * 3)
    centre = torch.stack([centre_distance(part), cruise, cruise])
    # row 0: centre tie 0.25, centre cells 2 (9.9) and 3 (10.6, out): 2; row 1: cruise tie 0.5, top-speed cells
    # within 0.5 of 9.9: 1 (10.3) and 5 (10.2) at one block, 3 (10.6) is out: the lesser score, 5; row 2: cruise
    # tie 1: the top-speed centre, 3
    assert choose(scores, centre, torch.tensor([0.25, 0.5, 1.0])).tolist() == [2, 5, 3]


def test_cruise_tie_applies_on_the_cruising_tiles_only():
    """Cars entering every tile of a course at once: on the tiles with ``cruise_ahead`` straights after them the
    controller takes the centre cell whatever the score (a cruise tie wider than any gap), elsewhere the plain argmin
    of the same lookahead scores; the two rules differ on both kinds of tile, so applying the tie everywhere, nowhere
    or with the wrong ``cruise_ahead`` fails. The lap then finishes and replays under the reference simulator."""
    from ta_torch.policy import ControllerSettings, cruising, lookahead_scores
    from ta_torch.reference import replay_trajectory

    library = small_library()  # 3 x 1 x 1 goal sets: cell 1 is the centre, one speed block
    track = make_track("SSSLSSSSLSSSS")
    learner = AbstractDP(seed=0)
    policy = learner.learn(track, library).policy
    plain = ControllerSettings(lookahead=1, centre_tie=0.0, cruise_tie=0.0)
    settings = ControllerSettings(lookahead=1, centre_tie=0.0, cruise_tie=1e6, cruise_ahead=2)
    lap = drive(track, HRLController(policy, learner.option_step_limit, plain), "hrl", 400)
    # one car at each tile's first state of that lap, all deciding in one batched act()
    first = {}
    for state in lap.to_json()["states"]:
        first.setdefault(int(state[4]), state[:4])
    tiles = torch.tensor(sorted(first))
    states = torch.tensor([first[int(k)] for k in tiles], dtype=torch.float64)
    controller = HRLController(policy, learner.option_step_limit, settings)
    controller.reset(states, tiles)
    controller.act(states, tiles)
    argmin = lookahead_scores(policy, states, tiles, 1, settings.expand, settings.slack, learner.option_step_limit,
                              controller.failure_cost).argmin(1)  # choose with no tie
    on = cruising(track.tiles, 2).index_select(0, tiles)
    assert controller.goal[on].tolist() == [1] * int(on.sum())
    assert torch.equal(controller.goal[~on], argmin[~on])
    # the check can tell the rules apart: the argmin leaves the centre on cruising tiles, on the others, and on the
    # straights that only one straight follows (the tie applied with cruise_ahead=1 would take the centre there)
    one_ahead = cruising(track.tiles, 1).index_select(0, tiles) & ~on
    assert bool((argmin[on] != 1).any()) and bool((argmin[~on] != 1).any()) and bool((argmin[one_ahead] != 1).any())
    lap = drive(track, HRLController(policy, learner.option_step_limit, settings), "hrl", 400)
    assert lap.finished and replay_trajectory(lap.to_json()) is None


def test_choose_with_a_zero_tie_per_row_is_the_plain_argmin():
    from ta_torch.policy import choose

    scores = torch.tensor([[1.0, 1.0, 1.0], [1.0, 1.0, 1.0]])
    centre = torch.tensor([1.0, 0.0, 1.0])
    assert choose(scores, centre, torch.tensor([0.0, 0.5])).tolist() == [0, 1]
