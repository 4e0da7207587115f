"""The abstract MDP: both learners on small tracks, the relativised outcome cache, and option cut-offs."""

from __future__ import annotations

import torch
from libraries import random_library, small_library
from reference_sim import replay_trajectory

from ta_torch.abstract import AbstractDP, AbstractQLearning
from ta_torch.evaluate import drive
from ta_torch.frames import TrackFrames
from ta_torch.option_model import tile_context
from ta_torch.options import OptionExecutor
from ta_torch.partition import Partition
from ta_torch.policy import AbstractPolicy, HRLController
from ta_torch.track import make_track


def test_tile_context_mirrors_right_turns():
    tiles = "SLRRSL"
    assert [tile_context(tiles, k) for k in range(len(tiles))] == ["SL", "LR", "LL", "LS", "SL", "LF"]


def test_dp_learns_a_lap_that_replays_and_reuses_outcomes_across_tiles():
    track = make_track("SSSSSSSSLSS")
    learner = AbstractDP(samples_per_cell=2)
    result = learner.learn(track, small_library())
    lap = drive(track, HRLController(result.policy, learner.option_step_limit), "hrl", 400)
    assert lap.finished and replay_trajectory(lap.to_json()) is None
    # straights followed by straights share one context: their entry states are simulated once
    assert result.stats["simulated"] == result.stats["distinct_entries"] < result.stats["model_samples"]
    assert set(result.stats["contexts"]) == {"SS", "SL", "LS", "SF"}


def test_abstract_qlearning_learns_a_lap_that_replays():
    track = make_track("SSLSS")
    learner = AbstractQLearning(n_cars=256, explore_cars=256, seed=2)
    result = learner.learn(track, small_library())
    assert result.stats["finishes"] > 0
    lap = drive(track, HRLController(result.policy, learner.option_step_limit), "hrl", 400)
    assert lap.finished and replay_trajectory(lap.to_json()) is None


def test_a_stuck_option_is_cut_off_and_another_is_chosen():
    library = random_library(Partition(2, 3, 1), seed=5)
    track = make_track("SSS")
    completion = torch.zeros(track.n_tiles, library.partition.n_cells, library.n_goals)
    policy = AbstractPolicy(completion, OptionExecutor(library, TrackFrames(track)))
    controller = HRLController(policy, option_step_limit=3)
    drive(track, controller, "hrl", 60)
    assert controller.cutoffs > 0
    assert len(controller.goals) > track.n_tiles  # it chose again after each cut-off


def test_tiles_the_dp_never_reaches_are_never_optimistic():
    """With a step limit no option can meet, the forward pass stops at tile 0: the tiles after it keep the failure
    cost, never the completion value 0 that would make them look free (SPEC section 4)."""
    learner = AbstractDP(option_step_limit=1, precompute=False)
    result = learner.learn(make_track("SSLS"), small_library())
    assert result.stats["model_tiles"] == 1
    assert bool((result.policy.completion[1:] == learner.failure_cost).all())
