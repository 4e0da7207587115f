"""The abstract MDP: both learners on small tracks, the relativised outcome cache, and option cut-offs."""

from __future__ import annotations

import pytest
import torch
from libraries import random_library, small_library
from reference_sim import replay_trajectory

from ta_torch.abstract import AbstractDP, AbstractQLearning
from ta_torch.evaluate import drive
from ta_torch.executor import OptionExecutor
from ta_torch.frames import TrackFrames
from ta_torch.option_model import tile_context
from ta_torch.partition import Partition
from ta_torch.policy import AbstractPolicy, ControllerSettings, HRLController
from ta_torch.track import make_track


def test_tile_context_mirrors_right_turns():
    tiles = "SLRRSL"
    assert [tile_context(tiles, k) for k in range(len(tiles))] == ["SL", "LR", "LL", "LS", "SL", "LF"]


def test_dp_learns_a_lap_that_replays_and_reuses_outcomes_across_tiles():
    track = make_track("SSSSSSSSLSS")
    learner = AbstractDP(samples_per_cell=2)
    result = learner.learn(track, small_library())
    lap = drive(track, HRLController(result.policy, learner.option_step_limit, ControllerSettings.argmin()), "hrl", 400)
    assert lap.finished and replay_trajectory(lap.to_json()) is None
    # straights followed by straights share one context: their entry states are simulated once
    assert result.stats["simulated"] == result.stats["distinct_entries"] < result.stats["model_samples"]
    assert set(result.stats["contexts"]) == {"SS", "SL", "LS", "SF"}


def test_abstract_qlearning_learns_a_lap_that_replays():
    track = make_track("SSLSS")
    learner = AbstractQLearning(n_cars=256, explore_cars=256, seed=2)
    result = learner.learn(track, small_library())
    assert result.stats["finishes"] > 0
    lap = drive(track, HRLController(result.policy, learner.option_step_limit, ControllerSettings.argmin()), "hrl", 400)
    assert lap.finished and replay_trajectory(lap.to_json()) is None


def test_a_stuck_option_is_cut_off_and_another_is_chosen():
    library = random_library(Partition(2, 3, 1), seed=5)
    track = make_track("SSS")
    completion = torch.zeros(track.n_tiles, library.partition.n_cells, library.n_goals)
    policy = AbstractPolicy(completion, OptionExecutor(library, TrackFrames(track)))
    controller = HRLController(policy, option_step_limit=3, settings=ControllerSettings.argmin())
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


def test_entry_buffers_keep_each_entrys_true_costs_beside_its_state():
    """Recorded entries keep the true costs given with them, slot by slot (the sweep and the restarts read them
    instead of interpolating them again); entries past a cell's last slot are dropped, costs and all."""
    from ta_torch.abstract.qlearning import EntryBuffers

    gen = torch.Generator().manual_seed(0)
    buffers = EntryBuffers(n_tiles=3, n_cells=2, size=3, n_goals=5)
    for _ in range(3):
        n = 7
        state = torch.rand(n, 4, generator=gen, dtype=torch.float64)
        tile, cell = torch.randint(0, 3, (n,), generator=gen), torch.randint(0, 2, (n,), generator=gen)
        buffers.record(state, tile, cell, state[:, :1].float() * torch.arange(1, 6))  # costs: a function of state
    assert int(buffers.filled.max()) <= 3
    for k in range(3):
        state, cell, costs = buffers.entries(k)
        assert torch.equal(costs, state[:, :1].float() * torch.arange(1, 6))
    state, tile, cell, costs = buffers.sample(50, gen)
    assert torch.equal(costs, state[:, :1].float() * torch.arange(1, 6))


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "torch"])
def test_epsilon_greedy_options_explore_only_options_that_finish_in_time(compiled):
    """``_choose``: greedy where no car explores; exploring cars (one draw each) pick options that can
    finish within the option step limit, uniformly: every such option comes up, about equally often; a car with no
    such option takes option 0. Both paths (``ta_torch.fused`` and torch) choose the same options."""
    from ta_torch import fused
    from ta_torch.abstract import qlearning

    def make_run():
        return qlearning._Run(AbstractQLearning(seed=0), make_track("SSLS"), random_library(Partition(3, 1, 1)),
                              qlearning.no_log)

    if compiled:
        run = make_run()
    else:
        with fused.disabled():
            run = make_run()
    assert (run.fused is not None) == (compiled and fused.available())
    gen = torch.Generator().manual_seed(1)
    scores = torch.rand(4000, 3, generator=gen)
    costs = torch.rand(4000, 3, generator=gen) * 10
    costs[:, 1] = 1000.0  # option 1 never finishes in time
    costs[:10] = 1000.0  # nor any option of the first ten cars
    assert torch.equal(run._choose(scores, costs, 0.0), scores.argmin(1))
    picked = run._choose(scores, costs, 1.0)
    assert set(picked[10:].tolist()) == {0, 2} and picked[:10].eq(0).all()
    assert 0.45 < float((picked[10:] == 2).float().mean()) < 0.55
    half = run._choose(scores, costs, 0.5)
    assert 0.3 < float((half != scores.argmin(1)).float().mean()) < 0.45  # half explore; a third of those pick greedy
