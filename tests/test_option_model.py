"""Option models: the entry band covers every entry state, stored tables give the same DP as simulating, files."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
from libraries import small_library

from ta_torch.abstract import AbstractDP
from ta_torch.executor import OptionExecutor
from ta_torch.frames import TrackFrames
from ta_torch.model_keys import decode_corners, decode_state, encode_state, entry_band, snap
from ta_torch.option_model import (
    FAILED,
    FINISHED,
    SKIPPED,
    ContextModel,
    ModelSettings,
    OptionModelError,
    going_on,
    model_dir,
    obtain_model,
    track_contexts,
)
from ta_torch.sim import TrackSim
from ta_torch.track import make_track


@pytest.mark.parametrize("tiles", ["SS", "SL", "LS", "LR"])
def test_every_state_entering_a_tile_snaps_into_its_entry_band(tiles):
    """Random cars in tile 0 take random actions; every one that enters tile 1 lands on a band node."""
    library = small_library()
    track = make_track(tiles, closed=False)
    sim, frames = TrackSim(track), TrackFrames(track)
    gen = torch.Generator().manual_seed(3)
    n = 50_000
    local = torch.rand(n, 4, generator=gen, dtype=torch.float64)
    turn = tiles[0] == "L"
    # anywhere in tile 0's box (behind its exit edge), even off the track: the band must hold whatever crosses
    local[:, 0] = local[:, 0] * (2.0 if turn else 1.0)
    local[:, 1] = local[:, 1] * (2.0 if turn else 1.0) - 0.5
    local[:, 2] = torch.randint(-18, 18, (n,), generator=gen).double() * math.radians(10)
    local[:, 3] = torch.randint(0, 5, (n,), generator=gen).double() * 0.1
    tile = torch.zeros(n, dtype=torch.long)
    state = frames.to_world(local, tile)
    out = sim.step(state, tile, torch.randint(0, 9, (n,), generator=gen))
    entered = out.advanced
    assert int(entered.sum()) > 300
    grid = library.sets["L" if tiles[1] != "S" else "S"].grid
    entry = frames.to_local(out.state[entered], out.tile[entered])
    _, key = snap(entry, grid)
    _, band = entry_band(grid)
    assert bool(torch.isin(key, band).all())


def test_dp_with_stored_tables_equals_dp_simulating_and_simulates_nothing(tmp_path):
    library = small_library()
    track = make_track("SLSSRSSLLS")
    plain = AbstractDP(samples_per_cell=2, precompute=False)
    simulating = plain.learn(track, library)
    expected = simulating.policy.completion
    assert simulating.stats["simulated"] > 0
    settings = AbstractDP(samples_per_cell=2).model_settings
    assert settings == plain.outcome_settings and plain.model_settings is None
    model, info = obtain_model(tmp_path, library, settings, track_contexts(track.tiles))
    assert info["built"] == track_contexts(track.tiles) == ["SS", "SL", "SR", "SF", "LS", "LL"] and info["loaded"] == []
    stored = AbstractDP(samples_per_cell=2).learn(track, library, model=model)
    assert torch.equal(stored.policy.completion, expected)
    assert stored.stats["simulated"] == 0
    # loaded from disk: the same tables, the same completion values, and the build cost still reported
    again, info2 = obtain_model(tmp_path, library, settings, track_contexts(track.tiles))
    assert info2["loaded"] == info["built"] and info2["built"] == [] and info2["cpu_s"] == pytest.approx(info["cpu_s"])
    assert torch.equal(AbstractDP(samples_per_cell=2).learn(track, library, model=again).policy.completion, expected)
    # in memory (no directory): the same tables built, nothing written
    before = sorted(tmp_path.rglob("*"))
    in_memory, info3 = obtain_model(None, library, settings, track_contexts(track.tiles))
    assert info3["built"] == info["built"] and info3["loaded"] == [] and info3["dir"] is None and info3["bytes"] == 0
    assert sorted(tmp_path.rglob("*")) == before
    assert torch.equal(AbstractDP(samples_per_cell=2).learn(track, library, model=in_memory).policy.completion, expected)


def test_a_model_of_other_settings_is_refused_by_the_learner_and_on_disk(tmp_path):
    library = small_library()
    settings = ModelSettings(stuck_slack=10)
    model, _ = obtain_model(tmp_path, library, settings, ["SS"])
    with pytest.raises(OptionModelError, match="stuck_slack=5"):
        AbstractDP(stuck_slack=5).learn(make_track("SS"), library, model=model)
    path = tmp_path / "SS.safetensors"
    with pytest.raises(OptionModelError, match="settings"):
        ContextModel.load(path, "SS", library, "whatever", dataclasses.replace(settings, stuck_slack=5))
    with pytest.raises(OptionModelError, match="option library it was built from"):
        ContextModel.load(path, "SS", library, "another-library", settings)
    before = path.read_bytes()
    path.write_bytes(before[: len(before) // 2])
    with pytest.raises(OptionModelError, match="truncated or corrupted"):
        obtain_model(tmp_path, library, settings, ["SS"])
    assert path.stat().st_size == len(before) // 2  # refused, never overwritten


def test_a_relearned_library_gets_its_own_model_directory(tmp_path):
    library = small_library()
    other = dataclasses.replace(library, stats={**library.stats, "cpu_s": library.stats.get("cpu_s", 0.0) + 1.0})
    settings = ModelSettings()
    lib_path = tmp_path / "options-3x1x1-abc.safetensors"
    assert model_dir(lib_path, library, settings) != model_dir(lib_path, other, settings)
    assert model_dir(lib_path, library, settings) != model_dir(lib_path, library, ModelSettings(stuck_slack=5))
    assert model_dir(lib_path, library, settings).parent == tmp_path


def test_unknown_context_is_refused():
    with pytest.raises(OptionModelError, match="'SX'"):
        ContextModel("SX", small_library(), ModelSettings())


def test_options_not_run_from_an_entry_are_stored_as_skipped():
    """Pruned options (and hopeless ones, expected to take longer than the step limit) are never run: they must
    be marked skipped, never taken for options that go on from where they started."""
    library = small_library()
    model = ContextModel("SS", library, ModelSettings(prune_margin=0.0))
    local, _ = entry_band(model.grid)
    code = model.simulate(local[:200])["code"]
    out = {"skipped": code == SKIPPED, "finished": code == FINISHED, "failed": code == FAILED}
    costs = model.executor.true_costs(model.frames.to_world(local[:200], torch.zeros(200, dtype=torch.long)),
                                      torch.zeros(200, dtype=torch.long))
    pruned = costs > costs.amin(1, keepdim=True)
    assert bool(pruned.any())
    assert bool(out["skipped"][pruned].all()) and not bool(out["skipped"][~pruned].any())
    assert not bool(out["finished"][pruned].any() or out["failed"][pruned].any())
    assert not bool(going_on(out)[pruned].any())
    assert bool((code[pruned] == SKIPPED).all())


def test_snapped_states_lie_exactly_on_float64_nodes():
    grid = small_library().sets["S"].grid
    local, _ = entry_band(grid)
    nodes = grid.node_coords()
    on_node = torch.isin(local[:, 0], nodes[:, 0]) & torch.isin(local[:, 1], nodes[:, 1])
    assert local.dtype == torch.float64 and bool(on_node.all())


def test_prune_margin_is_validated():
    with pytest.raises(ValueError, match=r"abstract\.prune_margin must be null or a finite number"):
        AbstractDP(prune_margin=-1.0)


def test_all_goal_true_costs_equal_the_executors():
    library = small_library()
    track = make_track("SL", closed=False)
    frames = TrackFrames(track)
    gen = torch.Generator().manual_seed(1)
    for k, kind in ((0, "S"), (1, "L")):
        local = torch.rand(500, 4, generator=gen, dtype=torch.float64)
        local[:, 2] = torch.randint(-18, 18, (500,), generator=gen).double() * math.radians(10)
        local[:, 3] = torch.randint(0, 5, (500,), generator=gen).double() * 0.1
        tile = torch.full((500,), k, dtype=torch.long)
        expected = OptionExecutor(library, frames).true_costs(frames.to_world(local, tile), tile)
        assert torch.allclose(library.sets[kind].true_costs_all_goals(local), expected, atol=1e-4)


@pytest.mark.parametrize("kind", ["S", "L"])
def test_corners_decoded_from_node_and_offset_equal_the_grids(kind):
    """The DP reads each outcome's true cost at its stored node and offset: the corners the grid locates, from states
    anywhere in the tile, the edges and beyond them included (clamped like ``grid.locate``)."""
    library = small_library()
    grid, opts = library.sets[kind].grid, library.sets[kind]
    gen = torch.Generator().manual_seed(2)
    nodes = grid.node_coords()
    local = nodes[torch.randint(0, len(nodes), (4000,), generator=gen)].clone()
    local[:, :2] += (torch.rand(4000, 2, generator=gen, dtype=torch.float64) - 0.5) * 3 * torch.tensor(grid.spacing[:2])
    key, offset = encode_state(local, grid)
    expected = grid.locate(decode_state(key, offset, grid))
    corners = decode_corners(key, offset, grid)
    assert torch.equal(corners.index, expected.index)
    assert torch.allclose(corners.weight, expected.weight, atol=1e-12, rtol=0)
    goal = torch.randint(0, library.n_goals, (4000,), generator=gen)
    costs = opts.true_costs_all_goals(decode_state(key, offset, grid)).gather(1, goal[:, None])[:, 0]
    assert torch.allclose(opts.true_costs_of(corners, goal), costs, atol=1e-4)


def test_contexts_built_from_one_shared_run_equal_contexts_simulated_alone():
    """``build_tables`` runs every option once per tile type (on its finish context) and simulates again only the runs
    that cross onto a point outside the next tile: every context's table is exactly the one simulated on its own."""
    from ta_torch.option_model import CONTEXTS, build_tables

    library = small_library()
    settings = ModelSettings()
    tables = build_tables(library, settings, CONTEXTS)
    assert sorted(tables) == sorted(CONTEXTS)
    again = {c: stats["simulated_again"] for c, (_, stats) in tables.items()}
    assert again["SF"] == again["LF"] == again["SS"] == 0 and again["SL"] > 0  # some miss the next turn's entry
    runs = len(entry_band(library.sets["S"].grid)[1]) * library.n_goals
    assert max(again.values()) < 0.05 * runs  # a few runs of a context simulated again, not the context
    for context in CONTEXTS:
        alone = ContextModel(context, library, settings)
        local, key = entry_band(alone.grid)
        alone.add(local, key)
        shared = tables[context][0].outcomes
        assert torch.equal(shared.keys, alone.outcomes.keys)
        for name in ContextModel.COLUMNS:
            assert torch.equal(shared.get(name, torch.arange(len(key))), alone.outcomes.get(name, torch.arange(len(key)))), (
                context, name)
