"""Values at every entry node (``ta_torch.entry_values``): the backward pass against a plain-Python backup that reads
the option model's rows and interpolates with ``grid.locate``, on both execution paths; the controller's scores at
nodes and between them; the DP's ``values=entry`` end to end."""

from __future__ import annotations

import math

import pytest
import torch
from libraries import small_library

import ta_torch.policy
from ta_torch import fused
from ta_torch.abstract import AbstractDP
from ta_torch.abstract.base import AbstractError
from ta_torch.entry_values import solve_entry_values
from ta_torch.evaluate import drive
from ta_torch.executor import OptionExecutor, run_options
from ta_torch.frames import TrackFrames
from ta_torch.model_keys import decode_state, entry_band, mirror_nodes, snap
from ta_torch.option_model import (
    FINISHED,
    GOING,
    ModelSettings,
    build_tables,
    next_mirrored,
    tile_context,
    track_contexts,
)
from ta_torch.policy import ControllerSettings, HRLController
from ta_torch.sim import start_states
from ta_torch.track import make_track

FAILURE = 1000.0


def _tables(tiles: str, thin: str | None = None, settings: ModelSettings | None = None):
    """The option model of ``tiles``'s contexts; ``thin``: a context whose table keeps only every other entry node and
    none at speed index 2 (so that some corners of landings, or all, are not in it)."""
    library, settings = small_library(), settings or ModelSettings()
    contexts = [c for c in track_contexts(tiles) if c != thin]
    tables = {name: table for name, (table, _) in build_tables(library, settings, contexts).items()}
    if thin is not None:
        grid = library.sets[thin[0]].grid
        local, key = entry_band(grid)
        keep = (torch.arange(len(key)) % 2 == 0) & (key % grid.size[3] != 2)  # and no node at speed index 2
        built = build_tables(library, settings, [thin], local=local[keep], key=key[keep])
        tables[thin] = built[thin][0]
    return library, tables


def _reference_value(tables, names, values, k, row, mirrored=False) -> float:
    """``W_k`` at one row, from its definition: a loop over the options, each landing (mirrored: ``(x, -y, -h, v)``)
    interpolated by ``grid.locate`` over the next table's rows (``values[k + 1]`` keyed by node)."""
    table = tables[names[k]]
    best = math.inf
    for g in range(table.n_goals):
        code = int(table.outcomes.columns["code"][row, g])
        q = float(table.outcomes.columns["steps"][row, g])
        if code == FINISHED:
            pass
        elif code != GOING:
            q += FAILURE
        else:
            grid = table.next_set.grid
            key = table.outcomes.columns["next_key"][row, g].reshape(1)
            end = decode_state(key, table.outcomes.columns["next_offset"][row, g].reshape(1, 2), grid)
            if mirrored:
                end[:, 1:3] = -end[:, 1:3]
            corners = grid.locate(end)
            nxt = tables[names[k + 1]]
            num = den = 0.0
            for node, w in zip(corners.index[0].tolist(), corners.weight[0].tolist()):
                _pos, found = nxt.outcomes.find(torch.tensor([node]))
                if w > 0 and bool(found[0]):
                    num, den = num + w * values[k + 1][node], den + w
            q += num / den if den > 1e-9 else FAILURE
        best = min(best, q)
    return best


@pytest.mark.parametrize("tiles", ["SLS", "SRS"])
@pytest.mark.parametrize("compiled", [True, False])
def test_backward_pass_equals_the_backup_from_its_definition(compiled, tiles):
    """On SLS and SRS (contexts SL or SR, LS, SF; SF's table holds every other entry node only; options cut off
    early; SRS's right turn reads the mirrored table LS, whose end states are mirrored in the next straight), rows
    drawn at random in every tile and the rows where an option failed or was not run: ``W_k`` equals the plain-Python
    backup of the stored outcomes with the reference's own ``W_{k+1}`` values, within float rounding; the compiled
    kernel and the torch path alike. Off-by-a-tile (reading ``W_k`` for ``W_{k+1}``), a missing failure cost, weights
    of corners outside the table, or an unmirrored landing after a right turn all change these values."""
    if compiled and not fused.available():
        pytest.skip("numba is not available")
    # options cut off as soon as they take longer than their true cost predicts, and not run beyond 6 steps
    _library, tables = _tables(tiles, thin="SF", settings=ModelSettings(option_step_limit=6, stuck_slack=0))
    track = make_track(tiles, closed=False)
    names = [tile_context(tiles, k) for k in range(len(tiles))]
    if compiled:
        ev = solve_entry_values(track, tables, FAILURE)
    else:
        with fused.disabled():
            ev = solve_entry_values(track, tables, FAILURE)
    gen = torch.Generator().manual_seed(0)
    read_failures = 0
    for k in reversed(range(len(tiles))):
        table = tables[names[k]]
        # the reference reads W_{k+1} by node, from the values under test only for the next tile
        by_node = {}
        if k + 1 < len(tiles):
            nxt = tables[names[k + 1]]
            by_node = {int(key): float(ev.values[k + 1, r]) for r, key in enumerate(nxt.outcomes.keys.tolist())}
        code = table.outcomes.columns["code"][:len(table.outcomes)]
        not_going = torch.nonzero(((code != GOING) & (code != FINISHED)).any(1)).flatten()[:10]
        read_failures += len(not_going)
        rows = torch.cat([torch.randperm(len(table.outcomes), generator=gen)[:25], not_going]).tolist()
        want = [_reference_value(tables, names, {k + 1: by_node}, k, r, tiles[k:k + 2] == "RS") for r in rows]
        got = ev.values[k, rows].tolist()
        assert got == pytest.approx(want, rel=1e-5, abs=1e-3)
    assert read_failures > 0  # the failure cost is read
    assert torch.isnan(ev.values[:, -1]).all()


def test_a_right_turn_into_a_straight_lands_where_the_mirrored_table_says_mirrored():
    """On SRS, options run on the track itself from entry nodes of the right turn end in the straight at the mirror
    image ``(x, -y, -h, v)`` of the end state that the turn's table (the mirrored context LS) stores; ``mirror_nodes``
    maps its nearest node to theirs."""
    library, tables = _tables("SRS")
    track = make_track("SRS", closed=False)
    assert [next_mirrored("SRS", k) for k in range(3)] == [False, True, False]
    table, frames = tables[tile_context("SRS", 1)], TrackFrames(track)
    ex = OptionExecutor(library, frames)
    rows = torch.arange(0, len(table.outcomes), 97)
    code = table.outcomes.columns["code"][rows]
    row, goal = (code == GOING).nonzero().unbind(1)
    row = rows[row]
    node = decode_state(table.outcomes.keys[row], torch.zeros(len(row), 2), table.grid)
    tile = torch.ones(len(row), dtype=torch.long)
    ran = run_options(ex, frames.to_world(node, tile), tile, goal, 100)
    assert bool((ran.tile == 2).all())
    real = frames.to_local(ran.state, ran.tile)
    stored = table.next_states(row)[torch.arange(len(row)), goal]
    assert torch.allclose(real[:, 0], stored[:, 0], atol=1e-6) and torch.allclose(real[:, 1], -stored[:, 1], atol=1e-6)
    heading = torch.remainder(real[:, 2] + stored[:, 2] + math.pi, 2 * math.pi) - math.pi
    assert torch.allclose(heading, torch.zeros_like(heading), atol=1e-6)
    grid = table.next_set.grid
    _, real_node = snap(real, grid)
    assert torch.equal(mirror_nodes(grid)[table.outcomes.columns["next_key"][row, goal].long()], real_node)


def test_compiled_and_torch_backups_agree_on_every_row():
    if not fused.available():
        pytest.skip("numba is not available")
    _library, tables = _tables("SSLS")
    track = make_track("SSLS", closed=False)
    compiled = solve_entry_values(track, tables, FAILURE)
    with fused.disabled():
        plain = solve_entry_values(track, tables, FAILURE)
    assert torch.allclose(compiled.finite_values(), plain.finite_values(), rtol=1e-5, atol=1e-3)


def test_scores_at_a_node_are_its_row_and_between_nodes_the_weighted_mean():
    """``EntryValues.parts`` at a node's own state is that row's (steps, onward); at a state between nodes it is the
    ``grid.locate`` weighted mean of its corners' rows (every corner in the band here)."""
    tiles = "SLS"
    _, tables = _tables(tiles)
    track = make_track(tiles, closed=False)
    ev = solve_entry_values(track, tables, FAILURE)
    table = tables[ev.context[1]]
    grid = table.grid
    row = int(torch.nonzero(ev.values[1, :len(table.outcomes)] < 100).flatten()[0])
    node_state = decode_state(table.outcomes.keys[row:row + 1], torch.zeros(1, 2), grid)
    steps, onward, known = ev.parts(node_state, torch.tensor([1]))
    assert bool(known.all())
    assert float((steps + onward).amin()) == pytest.approx(float(ev.values[1, row]), abs=1e-3)
    between = node_state.clone()
    between[:, 0] += 0.3 * grid.spacing[0]
    between[:, 1] += 0.6 * grid.spacing[1]
    corners = grid.locate(between)
    rows, found = table.outcomes.find(corners.index[0])
    assert bool(found.all())
    parts = [ev.parts(decode_state(table.outcomes.keys[r:r + 1], torch.zeros(1, 2), grid), torch.tensor([1]))[:2]
             for r in rows.tolist()]
    want = sum(w * (s + o) for w, (s, o) in zip(corners.weight[0].tolist(), parts))
    got = sum(ev.parts(between, torch.tensor([1]))[:2])
    assert torch.allclose(got, want, atol=1e-3)


def test_dp_with_entry_values_drives_the_argmin_lap_it_predicts():
    """``abstract.values=entry``: the plain argmin lap on SSLS finishes, decides once a tile, and its first decision
    predicts the value of the start state, ``W_0`` at the start node; the lap takes at least the steps of the model's
    best (snapped) path and not many more."""
    library = small_library()
    track = make_track("SSLS", closed=False)
    result = AbstractDP(values="entry").learn(track, library)
    policy = result.policy
    assert policy.completion is None and policy.entry is not None
    ctl = HRLController(policy, 100, ControllerSettings.argmin())
    lap = drive(track, ctl, "hrl", 500)
    assert lap.finished
    d = ctl.decisions()
    assert d.tile.tolist() == [0, 1, 2, 3]
    start, tile = start_states(track, 1)
    steps, onward = policy.parts(start, tile, torch.zeros(1, dtype=torch.long))
    predicted = float((steps + onward).amin())
    assert float(d.predicted_steps[0] + d.predicted_completion[0]) == pytest.approx(predicted, abs=1e-4)
    assert abs(lap.steps - predicted) <= 4


def test_the_argmin_lap_on_entry_values_runs_no_option_ahead(monkeypatch):
    """With ``lookahead=0`` every score comes from the tables: the look-ahead's option runs are never called (the
    car still drives its options, step by step), and a look-ahead of one tile calls them."""
    calls = []

    def counting(*args, **kwargs):
        calls.append(1)
        return run_options(*args, **kwargs)

    monkeypatch.setattr(ta_torch.policy, "run_options", counting)
    track = make_track("SSLS", closed=False)
    policy = AbstractDP(values="entry").learn(track, small_library()).policy
    assert drive(track, HRLController(policy, 100, ControllerSettings.argmin()), "hrl", 500).finished
    assert calls == []
    ahead = ControllerSettings(lookahead=1, centre_tie=0.0, cruise_tie=0.0)
    assert drive(track, HRLController(policy, 100, ahead), "hrl", 500).finished
    assert len(calls) >= len(track.tiles)


def test_entry_values_need_the_stored_model_at_every_node():
    with pytest.raises(AbstractError, match="values=entry"):
        AbstractDP(values="entry", precompute=False)
    with pytest.raises(AbstractError, match="snap_cells=1"):
        AbstractDP(values="entry", snap_cells=2)
    with pytest.raises(AbstractError, match="abstract.values must be one of cell, entry; got 'node'"):
        AbstractDP(values="node")
