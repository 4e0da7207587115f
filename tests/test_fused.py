"""The compiled option step and Algorithm 1's compiled batched step (ta_torch.fused) against their torch paths,
bit for bit."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch
from libraries import random_library, small_library

from ta_torch import fused
from ta_torch.abstract import AbstractQLearning
from ta_torch.bench import sample_cars
from ta_torch.frames import TrackFrames
from ta_torch.options import OptionExecutor, interpolate_rows
from ta_torch.partition import Partition
from ta_torch.random_track import random_track
from ta_torch.track import standard_track

pytestmark = pytest.mark.skipif(not fused.available(), reason="numba is not installed or TA_TORCH_FUSED=0")

TRACKS = [standard_track("m2"), standard_track("m4"), random_track(30, seed=3)]


def _executors(library, track):
    with fused.disabled():
        plain = OptionExecutor(library, TrackFrames(track))
    compiled = OptionExecutor(library, TrackFrames(track))
    assert plain._fused is None and compiled._fused is not None
    return plain, compiled


@pytest.mark.parametrize("track", TRACKS, ids=lambda t: t.name)
def test_fused_option_step_is_the_torch_step_bit_for_bit(track):
    """States spread over every tile (a quarter of the cars stopped, so that the look-ahead's second choice runs),
    every option: the same states, tiles and outcomes as the torch path."""
    gen = torch.Generator().manual_seed(1)
    library = random_library(Partition(3, 3, 2))
    plain, compiled = _executors(library, track)
    state, tile = sample_cars(track, 6000, gen)
    state[::4, 3] = 0.0
    goal = torch.randint(0, library.n_goals, (6000,), generator=gen)
    want, got = plain.step(state, tile, goal), compiled.step(state, tile, goal)
    assert want.crashed.any() and want.advanced.any() and not want.crashed.all()
    for name, a, b in zip(want._fields, want, got):
        assert torch.equal(a, b), name


def test_fused_option_step_runs_on_every_thread_count():
    gen = torch.Generator().manual_seed(2)
    library = random_library(Partition(2, 2, 1))
    plain, compiled = _executors(library, TRACKS[1])
    state, tile = sample_cars(TRACKS[1], 3000, gen)
    goal = torch.randint(0, library.n_goals, (3000,), generator=gen)
    want = plain.step(state, tile, goal)
    threads = torch.get_num_threads()
    try:
        for n in (1, 2):
            torch.set_num_threads(n)
            assert torch.equal(compiled.step(state, tile, goal).state, want.state)
    finally:
        torch.set_num_threads(threads)


@pytest.mark.parametrize("settings", [
    {},  # the defaults: explore, sweep
    {"lap_steps": 60, "epsilon_start": 0.5, "n_cars": 256},  # and laps from the start, exploring
    {"explore_cars": 1024, "explore_steps": 40, "min_entries": 10**9, "sweep_options": 0, "option_step_limit": 8},
], ids=["defaults", "laps", "explore-cut-off"])
def test_fused_algorithm_one_learns_the_torch_paths_tables_bit_for_bit(settings):
    """Algorithm 1 twice from one seed, compiled and in torch: the same completion values, visit counts, entry
    buffers and counters (so the same random draws, cut-offs and reductions of repeated entries)."""
    track, library = standard_track("m1"), small_library()
    runs = []
    for use in (False, True):
        learner = AbstractQLearning(seed=3, **settings)
        if use:
            result = learner.learn(track, library)
        else:
            with fused.disabled():
                result = learner.learn(track, library)
        runs.append(result)
    want, got = runs
    assert want.policy.executor._fused is None and got.policy.executor._fused is not None
    assert torch.equal(want.policy.completion, got.policy.completion)
    stats = [{k: v for k, v in r.stats.items() if k != "car_steps_per_s"} for r in runs]
    assert stats[0] == stats[1] and stats[0]["options"] > 0 and stats[0]["finishes"] > 0


def test_warm_up_compiles_the_types_the_engine_passes():
    """After the warm-up and a run, each kernel holds one compiled signature: the run compiled nothing more (a
    second signature would be compiled inside a timed stage)."""
    fused.warm_up()
    AbstractQLearning(n_cars=64, explore_cars=64, explore_steps=20, min_entries=2, lap_steps=10).learn(
        standard_track("m1"), small_library())
    kernels = [fused.executor_step, fused.entering, fused.update_completion, fused.record_entries,
               fused.choose_options, fused.option_limits]
    assert [len(k.signatures) for k in kernels] == [1] * len(kernels)


def test_true_costs_sum_the_weighted_corners_in_order():
    """interpolate_rows: ((w0 r0 + w1 r1) + w2 r2) + w3 r3, each product and sum rounded to float32: the order the
    compiled step follows."""
    gen = torch.Generator().manual_seed(4)
    weight = torch.rand(500, 4, generator=gen, dtype=torch.float64)
    rows = torch.rand(2000, 100, generator=gen) * 300
    w, r = weight.float(), rows.view(500, 4, 100)
    want = ((r[:, 0] * w[:, :1] + r[:, 1] * w[:, 1:2]) + r[:, 2] * w[:, 2:3]) + r[:, 3] * w[:, 3:]
    assert torch.equal(interpolate_rows(rows, weight), want)


def test_the_compiled_loops_leave_torchs_thread_count_alone():
    """Numba's OpenMP pool is torch's: starting it (the first compiled loop of a process) must not change the thread
    count torch was given (``threads=1``: the library's workers and every later stage read it)."""
    code = ("import torch; torch.set_num_threads(1); from ta_torch import fused; fused.warm_up(); "
            "print(torch.get_num_threads())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "1"


def test_the_compiled_step_places_the_options_tables_only_when_it_steps():
    """A stage that reads true costs only (the DP on its stored option model) must not hold the options' own
    tables: the executor's compiled step places them on its first step, not when it is made."""
    library = random_library(Partition(2, 2, 1))
    executor = OptionExecutor(library, TrackFrames(TRACKS[0]))
    assert executor._fused is not None and "succ" not in executor.merged._parts
    state, tile = sample_cars(TRACKS[0], 10, torch.Generator().manual_seed(5))
    executor.step(state, tile, torch.zeros(10, dtype=torch.long))
    assert "succ" in executor.merged._parts
