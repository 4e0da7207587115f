"""The compiled path (numba, ta_torch.fused): the option step and Algorithm 1's batched step against their torch
paths, bit for bit, and the kernels prone to off-by-ones (ta_torch.fused_kernels) against their torch counterparts on
edge values."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
import torch
from libraries import random_library, small_library

import ta_torch.fused_kernels as kernels
from ta_torch import fused
from ta_torch.abstract import AbstractQLearning
from ta_torch.abstract.qlearning import EntryBuffers
from ta_torch.abstract.steps import TorchSteps
from ta_torch.bench import sample_cars
from ta_torch.executor import OptionExecutor
from ta_torch.frames import TrackFrames
from ta_torch.option_tables import interpolate_rows
from ta_torch.partition import Partition
from ta_torch.random_tracks import random_track
from ta_torch.sim import HEADING_STEP, wrap_index
from ta_torch.track import make_track, standard_track

numba = pytest.importorskip("numba")
pytestmark = pytest.mark.skipif(not fused.available(), reason="numba is not installed or TA_TORCH_FUSED=0")

TRACKS = [standard_track("m2"), standard_track("m4"), random_track(30, seed=3)]


def _executors(library, track):
    with fused.disabled():
        plain = OptionExecutor(library, TrackFrames(track))
    compiled = OptionExecutor(library, TrackFrames(track))
    assert plain.fused is None and compiled.fused is not None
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


def _learn_both(track, library, settings):
    """Algorithm 1 twice from one seed, in torch (``fused.disabled()``) and on the compiled path."""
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
    assert want.policy.executor.fused is None and got.policy.executor.fused is not None
    assert torch.equal(want.policy.completion, got.policy.completion)
    stats = [{k: v for k, v in r.stats.items() if k != "car_steps_per_s"} for r in runs]
    assert stats[0] == stats[1] and stats[0]["options"] > 0
    return stats[0]


@pytest.mark.parametrize("settings", [
    {},  # the defaults: explore, sweep
    {"lap_steps": 60, "epsilon_start": 0.5, "n_cars": 256},  # and laps from the start, exploring
    {"explore_cars": 1024, "explore_steps": 40, "min_entries": 10**9, "sweep_options": 0, "option_step_limit": 8},
], ids=["defaults", "laps", "explore-cut-off"])
def test_fused_algorithm_one_learns_the_torch_paths_tables_bit_for_bit(settings):
    """Algorithm 1 twice from one seed, compiled and in torch: the same completion values, visit counts, entry
    buffers and counters (so the same random draws, cut-offs and reductions of repeated entries)."""
    stats = _learn_both(standard_track("m1"), small_library(), settings)
    assert stats["finishes"] > 0


M2_SETTINGS = {"n_cars": 512, "explore_cars": 512, "explore_steps": 40, "min_entries": 4, "lap_steps": 30,
               "epsilon_start": 0.5, "sweep_options": 2}


def test_fused_algorithm_one_on_left_and_right_turns_with_a_5x5x4_partition():
    """The same on m2 (left and right turns: mirrored tiles, recoded actions) with the default 5 x 5 x 4 goal cells
    (100 options) of a coarse random library: every phase, a second or two."""
    stats = _learn_both(standard_track("m2"), random_library(Partition(5, 5, 4)), M2_SETTINGS)
    assert stats["options"] > stats["failed_options"] and stats["entries_updated"] > 100


def _entry_kernels() -> dict:
    """The kernels Python calls (not only other kernels), read off the module: every dispatcher no kernel names."""
    dispatchers = {n: d for n, d in vars(kernels).items() if isinstance(d, numba.core.dispatcher.Dispatcher)}
    called = {name for d in dispatchers.values() for name in d.py_func.__code__.co_names}
    return {n: d for n, d in dispatchers.items() if n not in called}


def test_warm_up_compiles_the_types_the_engine_passes():
    """After the warm-up, every kernel Python calls holds a compiled signature (the kernels they call are compiled
    into them, or loaded with them from numba's cache), and runs of Algorithm 1 (m1's 3 x 1 x 1 library, m2's
    5 x 5 x 4) compile nothing more: a new signature would be compiled inside a timed stage."""
    entry = _entry_kernels()
    warmed = set(fused.warm_up.__code__.co_names) | set(fused.set_threads.__code__.co_names)
    assert {"executor_step", "entering", "sample_entries", "assign_restart", "start_pool"} <= set(entry) <= warmed
    fused.warm_up()
    before = {n: list(d.signatures) for n, d in entry.items()}
    assert all(len(sigs) == 1 for sigs in before.values()), before
    AbstractQLearning(n_cars=64, explore_cars=64, explore_steps=20, min_entries=2, lap_steps=10).learn(
        standard_track("m1"), small_library())
    AbstractQLearning(seed=1, **M2_SETTINGS).learn(standard_track("m2"), random_library(Partition(5, 5, 4)))
    assert {n: list(d.signatures) for n, d in entry.items()} == before


def test_wrap_is_sim_wrap_index_across_the_pi_boundary():
    """Heading lattice indices around +-18 (+-pi) and beyond a full turn either way."""
    index = torch.arange(-60, 61, dtype=torch.float64)
    got = torch.tensor([kernels.wrap(float(i)) for i in index], dtype=torch.float64)
    assert torch.equal(got, wrap_index(index))
    assert kernels.wrap(18.0) == -18.0 and kernels.wrap(-18.0) == -18.0 and kernels.wrap(17.0) == 17.0


def _edge_locals(grid) -> torch.Tensor:
    """Option-frame states on a tile type's grid edges: below the first node, on it, mid-cell, on the last node and
    past it in x and y; headings at -pi, pi (the periodic wrap) and beyond; speeds at 0 and the top node."""
    nx, ny = grid.size[0], grid.size[1]
    (x0, y0, h0, v0), (dx, dy, dh, dv) = grid.low, grid.spacing
    xs = [x0 - 0.01, x0, x0 + dx / 2, x0 + (nx - 1) * dx - 1e-9, x0 + (nx - 1) * dx, x0 + (nx - 1) * dx + 0.3]
    ys = [y0 - 0.01, y0, y0 + dy * 1.5, y0 + (ny - 1) * dy, y0 + (ny - 1) * dy + 0.2]
    hs = [h0, h0 + dh, -h0 - dh, -h0, -h0 + dh]
    vs = [v0, v0 + dv, v0 + (grid.size[3] - 1) * dv, v0 + grid.size[3] * dv]
    return torch.tensor([(x, y, h, v) for x in xs for y in ys for h in hs for v in vs], dtype=torch.float64)


def test_locate_is_the_planar_locator_on_the_grids_edges():
    """``locate`` of the merged grids (both tile types, their node offsets) against ``MergedTables.locate``: the
    first and last nodes, past them, the periodic heading at +-pi, the top speed."""
    library = random_library(Partition(5, 5, 4))
    executor = OptionExecutor(library, TrackFrames(make_track("SLS")))
    merged, locator = executor.merged, executor.fused.locator
    for turn, kind in ((0, "S"), (1, "L")):
        local = _edge_locals(library.sets[kind].grid)
        want = merged.locate(local, torch.full((len(local),), turn, dtype=torch.long))
        for row, index, weight in zip(local.tolist(), want.index.tolist(), want.weight.tolist()):
            nodes, w = kernels.locate(tuple(row), turn, *locator)
            assert (list(nodes), list(w)) == (index, weight), row


@pytest.mark.parametrize("tiles", ["SLS", "LSS", "RSS"])
def test_exit_cell_is_the_partitions_cell_on_block_boundaries(tiles):
    """``exit_cell`` of cars leaving tile 0 (its pose the identity: the exit coordinates exact) against
    ``OptionExecutor.exit_cell``: lateral offsets on every block boundary of 5 x 5 x 4 and just either side, past
    the edges; every heading of the lattice (block boundaries, +-pi); every speed."""
    library = random_library(Partition(5, 5, 4))
    executor = OptionExecutor(library, TrackFrames(make_track(tiles)))
    p, turn = library.partition, tiles[0] != "S"
    offsets = [b / p.n_u - 0.5 + e for b in range(p.n_u + 1) for e in (-1e-9, 0.0, 1e-9)] + [-0.7, 0.7]
    rows = []
    for ey in offsets:
        x, y = (kernels.tcy - ey, 1.0) if turn else (1.0, ey)
        if tiles[0] == "R":
            y = -y
        rows += [(x, y, i * HEADING_STEP, v / 10) for i in range(-18, 18) for v in range(5)]
    state = torch.tensor(rows, dtype=torch.float64)
    want = executor.exit_cell(state, torch.zeros(len(state), dtype=torch.long))
    st = executor.fused
    got = [kernels.exit_cell(st.poses, st.turn, 0, *r, float(p.n_u), float(p.n_h), float(p.n_v)) for r in rows]
    assert got == want.tolist()
    assert len(set(got)) > p.n_cells // 2


def test_option_limits_round_up_and_stop_at_the_step_limit():
    """``option_limits`` against the torch path's on whole and fractional costs, at and past the step limit, inf."""
    learner = AbstractQLearning(option_step_limit=20, stuck_slack=3)
    values = [0.0, 0.5, 1.0, np.nextafter(np.float32(1), np.float32(2)), 16.0, 16.5, 17.0, 19.5, 20.0, 25.0, math.inf]
    costs = torch.tensor(values, dtype=torch.float32)[None, :].expand(len(values), -1).contiguous()
    goal = torch.arange(len(values))  # car j's option j: cost values[j]
    out = np.empty(len(goal), dtype=np.int64)
    kernels.option_limits(costs.numpy(), goal.numpy(), np.float32(20), np.float32(3), out)
    want = TorchSteps(None, None, None, learner).limits(costs, goal)
    assert out.tolist() == want.tolist() == [3, 4, 4, 5, 19, 20, 20, 20, 20, 20, 20]


def test_first_min_and_choose_options_take_the_first_of_tied_options():
    """``first_min`` is ``torch.min(1).indices`` on ties (the first), infinities included; ``choose_options``'s
    exploring cars take the ``floor(u n)``-th allowed option at ``u = 0`` and the float32 just below 1."""
    gen = torch.Generator().manual_seed(6)
    scores = torch.randint(0, 3, (300, 7), generator=gen).float()
    scores[:20] = math.inf
    scores[20:40, -1] = -1.0  # the last one least
    assert [kernels.first_min(r) for r in scores.numpy()] == scores.min(1).indices.tolist()
    costs = torch.randint(0, 40, (300, 7), generator=gen).float()  # step limit 20: about half allowed
    costs[40:50] = 100.0  # none allowed: option 0
    explore = torch.arange(0, 300, 2)
    below_one = float(np.nextafter(np.float32(1), np.float32(0)))
    pick = torch.tensor([0.0, below_one, 0.5] * 50, dtype=torch.float32)
    learner = AbstractQLearning(option_step_limit=20)
    want = TorchSteps(None, None, None, learner).choose(scores, costs, explore, pick)
    got = np.empty(300, dtype=np.int64)
    kernels.choose_options(scores.numpy(), costs.numpy(), explore.numpy(), pick.numpy(), np.float32(20), got)
    assert got.tolist() == want.tolist()


def test_record_entries_fills_the_torch_buffers_slots():
    """``record_entries`` against ``EntryBuffers.record``: cars of one (tile, cell) in car order into consecutive
    slots, the last slot filled, the ones past it dropped, over several rounds."""
    gen = torch.Generator().manual_seed(7)
    torch_buffers, compiled = EntryBuffers(3, 4, 3, 5), EntryBuffers(3, 4, 3, 5)
    for n in (1, 6, 9, 20):
        state = torch.rand(n, 4, generator=gen, dtype=torch.float64)
        tile, cell = torch.randint(0, 3, (n,), generator=gen), torch.randint(0, 2, (n,), generator=gen)
        costs = torch.rand(n, 5, generator=gen)
        torch_buffers.record(state, tile, cell, costs)
        kernels.record_entries(compiled.state.view(-1, 4).numpy(), compiled.costs.view(-1, 5).numpy(),
                               compiled.filled.view(-1).numpy(), state.numpy(), tile.numpy(), cell.numpy(),
                               costs.numpy(), 4, 3)
        for name in ("state", "costs", "filled"):
            assert torch.equal(getattr(compiled, name), getattr(torch_buffers, name)), name
    assert int(torch_buffers.filled.max()) == 3 and int(torch_buffers.filled[:, 2:].sum()) == 0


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
    assert executor.fused is not None and "succ" not in executor.merged._parts
    state, tile = sample_cars(TRACKS[0], 10, torch.Generator().manual_seed(5))
    executor.step(state, tile, torch.zeros(10, dtype=torch.long))
    assert "succ" in executor.merged._parts
