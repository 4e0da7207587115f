"""Memory estimates (``ta_torch.memory``): a stage that would not fit stops with the estimate and the setting to
change; the paper's setting (m4, the 5 x 5 x 4 partition, the SPEC grid) fits in 24 GiB."""

from __future__ import annotations

import functools
import re
import time

import hydra
import pytest
import torch

import ta_torch.app
import ta_torch.memory
from ta_torch.abstract import AbstractQLearning
from ta_torch.domain import GridSpacing, TrackDomain
from ta_torch.learners.settings import QLearning, ValueIteration
from ta_torch.learners.value_iteration import EXPAND_NODES
from ta_torch.memory import (
    EXPAND_BYTES,
    FLAT_NODE_BYTES,
    ROW_BYTES,
    MemoryBudgetError,
    check_memory,
    flat_bytes,
    flat_parts,
    library_bytes,
    stored_sets_bytes,
)
from ta_torch.partition import Partition
from ta_torch.peak_memory import PeakRSS, current_rss_bytes
from ta_torch.random_tracks import random_track
from ta_torch.sim import N_ACTIONS
from ta_torch.track import make_track, standard_track

GiB = 2**30
PAPER = Partition(5, 5, 4)
SPEC_GRID = GridSpacing()

m4 = functools.cache(lambda: standard_track("m4"))  # its overlap check takes a moment
tiny = functools.cache(lambda: make_track("SSLS"))



@pytest.fixture
def compose_plan():
    with hydra.initialize_config_dir(config_dir=ta_torch.app.CONF_DIR, version_base="1.3"):
        yield lambda overrides: ta_torch.app.plan(hydra.compose("config", overrides=overrides))


ESTIMATE = r"needs about \d+\.\d GiB \(.*\) but only \d+\.\d GiB is available"


def test_m4_flat_q_grid_size():
    """The flat baseline's Q-grid of m4 on the SPEC grid: nodes x 9 actions x 4 bytes (SPEC section 4)."""
    nodes = TrackDomain(m4(), SPEC_GRID).n_nodes
    straight, turn = SPEC_GRID.tile_grid(False).n_nodes, SPEC_GRID.tile_grid(True).n_nodes
    assert (straight, turn) == (21 * 21 * 36 * 5, 41 * 41 * 36 * 5)
    assert nodes == 48 * straight + 6 * turn == 5_625_720
    assert nodes * N_ACTIONS * 4 == 202_525_920  # 193 MiB
    # with the per-node tables, and the Q-grid formed from the successor values EXPAND_NODES nodes at a time
    assert flat_bytes(m4(), SPEC_GRID) == nodes * (11 * 4 + FLAT_NODE_BYTES) + EXPAND_NODES * EXPAND_BYTES + \
        16384 * N_ACTIONS * ROW_BYTES * 4
    assert 0.9 * GiB < flat_bytes(m4(), SPEC_GRID) < 1.5 * GiB


@pytest.mark.parametrize("learner", [None, ValueIteration(), QLearning()], ids=["default", "vi", "qlearning"])
def test_paper_setting_fits_in_24_gib(learner):
    need = check_memory(m4(), SPEC_GRID, PAPER, available=24 * GiB, learner=learner, abstract=AbstractQLearning())
    assert set(need) == {"flat", "library", "abstract"}
    assert need["flat"] < 1.5 * GiB
    # the option sets alone: 100 goals x 275,220 live nodes x 2 floats (successor values and true costs)
    assert stored_sets_bytes(SPEC_GRID, PAPER) == 100 * (21 * 21 + 1088) * 180 * 2 * 4
    if isinstance(learner, QLearning):  # 9 action costs a node, and the (G, M, A) table the learner returns
        assert 2 * GiB < need["library"] < 4 * GiB
    else:  # and value iteration's node values and working set
        assert stored_sets_bytes(SPEC_GRID, PAPER) < need["library"] < 1 * GiB
    assert need["abstract"] < 0.1 * GiB
    if learner is None:
        assert need["library"] == library_bytes(SPEC_GRID, PAPER)


def test_estimates_are_returned_without_a_budget():
    need = check_memory(tiny(), GridSpacing(dx=0.25, dy=0.25), None, available=None)
    assert set(need) == {"flat"} and need["flat"] > 0


@pytest.mark.parametrize(
    ("stage", "args", "available", "fix"),
    [
        ("flat", {"track": "m4", "partition": None}, 0.1,
         (r"a coarser grid \(grid\.dx, grid\.dy\) or a shorter track \(track\.n_tiles of track=random, or "
          r"track\.tiles\), or switch the stage off \(stages\.flat=false\)")),
        ("library", {"track": None, "partition": PAPER}, 0.5,
         (r"fewer goal sets \(partition\.n_u, n_h, n_v\) or a coarser grid \(grid\.dx, grid\.dy\), "
          r"or switch the stage off \(stages\.hrl=false\)")),
        ("library", {"track": None, "partition": PAPER, "learner": ValueIteration(chunk_nodes=10**7)}, 8.0,
         r"smaller chunks \(low_level\.chunk_nodes\)"),
        ("flat", {"track": "tiny", "partition": None, "learner": QLearning(n_cars=10**10)}, 24.0,
         r"fewer cars \(low_level\.n_cars\), or switch the stage off \(stages\.flat=false\)"),
        ("library", {"track": None, "partition": Partition(1, 1, 1), "learner": QLearning(n_cars=10**10)}, 24.0,
         r"fewer cars \(low_level\.n_cars\), or switch the stage off \(stages\.hrl=false\)"),
        ("abstract", {"track": None, "partition": Partition(1, 1, 1), "abstract": AbstractQLearning(n_cars=10**10)},
         24.0, r"fewer cars \(abstract\.n_cars\), or switch the stage off \(stages\.hrl=false\)"),
    ],
    ids=["flat grid", "library goals", "vi chunks", "flat cars", "library cars", "abstract cars"],
)
def test_too_little_memory_names_the_estimate_and_the_setting(stage, args, available, fix):
    args = dict(args)
    track = {"m4": m4, "tiny": tiny}.get(args.pop("track"), lambda: None)()
    spacing = SPEC_GRID if track is not tiny() else GridSpacing(dx=0.25, dy=0.25)
    with pytest.raises(MemoryBudgetError) as info:
        check_memory(track, spacing, args.pop("partition"), available=int(available * GiB), **args)
    message = str(info.value)
    assert isinstance(info.value, MemoryError)
    assert re.search(rf"the {stage} stage {ESTIMATE}", message), message
    assert f"only {available:.1f} GiB is available" in message
    assert re.search(fix, message), message
    estimate = float(re.search(r"needs about (\d+\.\d) GiB", message).group(1))
    assert estimate > available


def test_ten_billion_cars_are_terabytes_not_a_crash():
    with pytest.raises(MemoryBudgetError, match=r"needs about \d{4,}\.\d GiB"):
        check_memory(tiny(), GridSpacing(dx=0.25, dy=0.25), None, available=24 * GiB, learner=QLearning(n_cars=10**10))


def test_the_dp_estimate_counts_its_sampled_outcomes_per_model_entry():
    """The DP keeps G outcomes per sampled model entry until its backward pass: the estimate grows with G squared and
    with the track (its tiles bound the entries), and a budget below it refuses the stage."""
    from ta_torch.abstract import AbstractDP
    from ta_torch.memory import SAMPLED_OUTCOME_BYTES, abstract_parts

    def outcomes(partition, track):
        parts = abstract_parts(SPEC_GRID, partition, AbstractDP(), track)
        return next(p.bytes for p in parts if p.what.startswith("outcomes of the sampled"))

    samples = AbstractDP().samples_per_cell
    assert outcomes(PAPER, m4()) == 54 * samples * 100 * 100 * SAMPLED_OUTCOME_BYTES  # (tiles x samples x G) x G
    assert outcomes(Partition(7, 7, 4), m4()) > 3 * outcomes(PAPER, m4())
    assert outcomes(PAPER, tiny()) < outcomes(PAPER, m4())
    with pytest.raises(MemoryBudgetError, match=r"the abstract stage needs about .*outcomes of the sampled"):
        check_memory(None, SPEC_GRID, Partition(7, 7, 4), available=1.5 * GiB, abstract=AbstractDP(samples_per_cell=32),
                     hrl_track=m4())


def test_a_track_too_long_for_the_budget_is_refused_naming_its_size_and_the_setting(compose_plan, monkeypatch):
    """plan() checks memory before anything is allocated: a 400-tile course with 4 GiB free is refused at once, with
    the track's size and the settings that shrink it; nothing near the estimate was allocated."""
    monkeypatch.setattr(ta_torch.memory, "available_bytes", lambda: 4 * GiB)
    before = current_rss_bytes()
    with pytest.raises(MemoryBudgetError) as info:
        compose_plan([f"track.tiles={'S' * 400}", "+method=flat"])
    message = str(info.value)
    assert re.search(r"the flat stage needs about \d+\.\d GiB \(flat Q-grid \(400 tiles, 31,752,000 nodes\) 1\.1 GiB, "
                     r"successor values and per-node tables 3\.8 GiB, forming the Q-grid", message), message
    assert "only 4.0 GiB is available; use a coarser grid (grid.dx, grid.dy) or a shorter track (track.n_tiles of " \
           "track=random, or track.tiles)" in message
    assert current_rss_bytes() - before < 0.5 * GiB


# Measured (ta-torch +method=flat track=random track.n_tiles=<n> track.seed=1 track.closed=<lap> threads=1): what
# the flat stage added to the process, flat.peak_rss_mib - flat.rss_before_mib (MiB), of a lone run
MEASURED_FLAT_MIB = {(24, 1, True): 476.2, (50, 1, False): 1048.0, (100, 1, False): 1973.5}


@pytest.mark.parametrize("key", sorted(MEASURED_FLAT_MIB))
def test_the_flat_estimate_bounds_the_measured_peaks(key):
    n, seed, closed = key
    track = random_track(n, seed, closed)
    need = sum(p.bytes for p in flat_parts(track, SPEC_GRID, ValueIteration()))
    assert 1.1 * MEASURED_FLAT_MIB[key] * 2**20 <= need <= 2.0 * MEASURED_FLAT_MIB[key] * 2**20


def test_peak_rss_sees_an_allocation_inside_the_block():
    with PeakRSS(interval_s=0.005) as outside:
        pass
    with PeakRSS(interval_s=0.005) as peak:
        block = torch.ones(64 * 2**20 // 4)  # 64 MiB, touched
        time.sleep(0.05)
        del block
    summary = peak.summary()
    assert summary["peak_rss_mib"] - summary["rss_before_mib"] >= 60
    assert outside.summary()["peak_rss_mib"] - outside.summary()["rss_before_mib"] < 60
    with pytest.raises(ValueError, match="interval_s must be > 0"):
        PeakRSS(interval_s=0)
