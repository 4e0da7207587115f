"""Known answers that a broken learner gets wrong.

Each test below fails when one piece of a learner is broken on purpose (the note on each says which): an option's
true cost against the steps its policy takes on a straight where they are exact; the DP's predicted cost against
the lap its controller drives; the onward values the DP reads against the options' true costs (not the
pseudo-reward-polluted values); Algorithm 1's completion values against the DP's on the same library.
"""

from __future__ import annotations

import functools
import math

import pytest
import torch
from libraries import small_library, speed_library

from ta_torch.abstract import AbstractDP, AbstractQLearning
from ta_torch.evaluate import drive
from ta_torch.executor import OptionExecutor, run_options
from ta_torch.frames import TrackFrames
from ta_torch.model_keys import entry_band, snap
from ta_torch.option_model import ContextModel, ModelSettings, going_on
from ta_torch.policy import ControllerSettings, HRLController
from ta_torch.sim import start_states
from ta_torch.track import make_track


@functools.cache
def learned(tiles: str, learner: str, seed: int = 0):
    """A track, its abstract learner's result on ``small_library`` and the lap its controller drives."""
    track = make_track(tiles)
    abstract = (AbstractDP(seed=seed, precompute=False) if learner == "dp"
                else AbstractQLearning(n_cars=1024, explore_cars=512, seed=seed))
    result = abstract.learn(track, small_library())
    lap = drive(track, HRLController(result.policy, abstract.option_step_limit, ControllerSettings.argmin()), "hrl", 500)
    start, tile = start_states(track, 1)
    predicted = float(result.policy.entry_value(start, tile, torch.zeros(1, dtype=torch.long))[0])
    return track, result, lap, predicted


def test_option_true_costs_are_the_steps_their_policy_takes_on_a_straight():
    """Broken on purpose by freezing value iteration's true costs at their start values (an option's then start at
    the goal-free cost, the fewest steps to leave the tile, and stay there): they are then no longer the steps an
    option takes where it must go out of its way. Down the middle of a straight at top speed, the centre goal's
    option goes straight on: from x it takes ``floor((1 - x) / 0.4) + 1`` steps, exactly, and every node on its way
    is a grid node (the goal-free cost too, so this part alone cannot tell frozen true costs apart). The right
    third's option from the left edge of the lane (y = 0.4, top speed) must cross 0.57 m to y < -1/6: three steps,
    turning 10, 20 and 30 degrees, carry it 0.4 (sin 10 + sin 20 + sin 30) = 0.41 m sideways, so it takes at least
    4 steps where straight on leaves in 3; run on the track it does cross, and its true cost says so."""
    opts = small_library().sets["S"]
    grid = opts.grid
    x = torch.arange(0.0, 1.0001, 0.1, dtype=torch.float64)
    local = torch.stack([x, torch.zeros_like(x), torch.zeros_like(x), torch.full_like(x, 0.4)], 1)
    corners = grid.locate(local)
    assert bool((corners.weight.max(1).values > 1 - 1e-9).all())  # every query is a node
    centre = 1  # goal cell 1 of 3 lateral blocks: |u| < 1/6 m
    want = torch.floor((1.0 - x + 1e-9) / 0.4) + 1
    got = opts.true_costs_all_goals(local)[:, centre].double()  # at nodes: the stored values themselves
    assert torch.allclose(got, want, atol=1e-3), (got, want)
    right = 0  # goal cell 0: u < -1/6 m
    start = torch.tensor([[0.0, 0.4, 0.0, 0.4]], dtype=torch.float64)  # a node; straight on leaves in 3 steps
    track = make_track("SSS", closed=False)
    run = run_options(OptionExecutor(small_library(), TrackFrames(track)), start.clone(),
                      torch.zeros(1, dtype=torch.long), torch.full((1,), right), 100)
    assert int(run.tile[0]) == 1 and float(run.state[0, 1]) < -1 / 6 and int(run.steps[0]) >= 4  # it crossed
    cost = float(opts.true_costs_all_goals(start)[0, right])
    assert cost > 3.5 and abs(cost - int(run.steps[0])) < 1, (cost, run.steps)  # frozen: 3, the goal-free cost


def test_option_true_costs_are_the_steps_the_options_take_when_run_on_the_track():
    """Broken on purpose by freezing value iteration's true costs at their start values: the slow option, which must
    brake before the exit, then claims a cost it does not take (the cap, or the fewest steps to leave the tile). Run
    from the start line at top speed down the middle, every option's true cost is the number
    of steps it takes on the track (its states stay on grid nodes: 0.1 m divides every step)."""
    library = speed_library()
    track = make_track("SSS", closed=False)
    state, tile = start_states(track, 2)
    state[:, 3] = 0.4  # top speed
    goal = torch.arange(2)
    run = run_options(OptionExecutor(library, TrackFrames(track)), state, tile, goal, 100)
    assert bool((run.tile == 1).all()) and not bool(run.failed.any())  # both left tile 0 for tile 1
    predicted = library.sets["S"].true_costs_all_goals(TrackFrames(track).to_local(state, tile))[goal, goal]
    assert torch.allclose(predicted.double(), run.steps.double(), atol=0.5), (predicted, run.steps)
    assert int(run.steps.max() - run.steps.min()) >= 1  # braking costs a step: the test tells the two apart


def test_the_dps_predicted_cost_is_the_lap_it_drives():
    """Broken on purpose by dropping the next tile's completion values from the DP's backward pass
    (``target = onward.amin(-1)`` without ``+ rows``): the prediction from the start is then a few steps, the
    lap dozens."""
    for tiles in ("SSLSSRSS", "SRSLSSSL"):
        _, _, lap, predicted = learned(tiles, "dp")
        assert lap.finished
        assert abs(predicted - lap.steps) <= 0.1 * lap.steps, (tiles, predicted, lap.steps)


def test_the_onward_values_the_dp_reads_are_true_costs_not_pseudo_costs():
    """Broken on purpose by having the option model's onward values read the pseudo-reward-polluted values (the
    least action cost of ``q``) instead of the true costs ``v_true``: the two differ by the pseudo-reward wherever
    an option cannot reach its own cell, and the DP must read the true ones (SPEC section 4): of the option best at
    the node nearest each outcome, valued at the outcome itself, plus the next tile's completion value of its cell."""
    library = small_library()
    model = ContextModel("SS", library, ModelSettings())
    local, key = entry_band(model.grid)
    out = model.lookup(local[:300], key[:300])
    g = library.n_goals
    going = going_on(out)
    nxt = model.next_states(out["pos"])[going]  # the next tile's option-frame end states, (m, 4)
    expected = library.sets["S"].true_costs_all_goals(nxt)  # (m, G)
    for j in range(g):  # only option j goes on cheaply: the onward value is its true cost
        following = torch.full((g, g), 1e4)
        following[:, j] = 0.0
        assert torch.allclose(model.best_onward(out, following)[going], expected[:, j], atol=1e-4)
    # in general: the option best at the nearest node, valued at the end state, with its completion value
    following = torch.rand(g, g, generator=torch.Generator().manual_seed(0)) * 20
    at_node = library.sets["S"].true_costs_all_goals(snap(nxt, library.sets["S"].grid)[0])
    best = (at_node + following[out["cell"][going]]).argmin(1, keepdim=True)
    onward = model.best_onward(out, following)
    want = (expected + following[out["cell"][going]]).gather(1, best)[:, 0]
    assert torch.allclose(onward[going], want, atol=1e-4)
    assert bool(torch.isinf(onward[~going]).all())
    corners = library.sets["S"].grid.locate(nxt)
    policy = library.sets["S"].policy  # the interpolated action costs execution reads, least over the actions
    polluted = torch.stack([policy.costs(corners, torch.full((len(nxt),), j)).amin(-1) for j in range(g)], 1)
    assert float((polluted - expected).abs().max()) > 4.0  # the pseudo-reward (5 a block) shows somewhere


@pytest.mark.parametrize("tiles", ["SSLSSRSS", "SRSLSSSL"])
def test_algorithm1_learns_the_completion_values_the_dp_computes(tiles):
    """Broken on purpose by making Algorithm 1's completion update a no-op: its values then stay at 0 and its
    prediction from the start is a few steps, not the lap. On small tracks its prediction from the start and its
    lap agree with the DP's on the same library."""
    *_, dp_lap, dp_predicted = learned(tiles, "dp")
    *_, a1_lap, a1_predicted = learned(tiles, "qlearning")
    assert a1_lap.finished and dp_lap.finished
    assert abs(a1_predicted - dp_predicted) <= 0.1 * dp_predicted, (a1_predicted, dp_predicted)
    assert abs(a1_lap.steps - dp_lap.steps) <= max(2, math.ceil(0.05 * dp_lap.steps)), (a1_lap.steps, dp_lap.steps)


def test_algorithm1_and_the_dp_agree_on_a_small_closed_track():
    tiles = "SSLSSLSSLSSL"
    track, *_, dp_lap, _ = learned(tiles, "dp")
    assert track.closed
    *_, a1_lap, _ = learned(tiles, "qlearning")
    assert a1_lap.finished and abs(a1_lap.steps - dp_lap.steps) <= 2, (a1_lap.steps, dp_lap.steps)
