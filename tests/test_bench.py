"""Smoke test of ``python -m ta_torch.bench``: tiny sizes, no compile, the JSON keys; never asserts on speed."""

from __future__ import annotations

import json

import torch

from ta_torch import bench
from ta_torch.reference import RefTrack, inside
from ta_torch.track import make_track


def test_bench_quick_smoke(tmp_path, capsys):
    out = tmp_path / "bench.json"
    argv = ["--quick", "--no-compile", "--sizes", "1,64", "--scalar-steps", "50", "--queries", "128",
            "--target-s", "0.001", "--option-cars", "256", "--option-goals", "2", "--out", str(out)]
    results = bench.main(argv)
    assert json.loads(out.read_text()) == json.loads(json.dumps(results))
    assert set(results) == {"meta", "sim", "scalar", "ratio", "interpolation", "options"}
    assert results["meta"]["compile"] is False and results["meta"]["quick"] is True
    sim = results["sim"]
    assert sim["track"] == "m4" and sim["compile_s"] is None
    assert [row["n"] for row in sim["results"]] == [1, 64]
    for row in sim["results"]:
        assert row["eager_car_steps_per_s"] > 0 and row["compiled_car_steps_per_s"] is None
    assert results["scalar"]["steps"] == 50 and results["scalar"]["car_steps_per_s"] > 0
    assert results["ratio"]["n"] == 64 and results["ratio"]["eager"] > 0 and results["ratio"]["compiled"] is None
    interp = results["interpolation"]
    assert interp["grid"] == [21, 21, 36] and interp["channels"] == 9 and interp["queries"] == 128
    for key in ("ta_torch_queries_per_s", "ta_torch_interpolate_only_queries_per_s", "grid_sample_queries_per_s",
                "ratio"):
        assert interp[key] > 0
    assert interp["max_abs_diff"] < 1e-4  # both read the same grid
    opts = results["options"]
    assert opts["n"] == 256 and opts["goals"] == 2 and opts["same_actions"] is True  # one policy, two forms
    assert opts["successor_car_steps_per_s"] > 0 and opts["action_costs_car_steps_per_s"] > 0
    table = capsys.readouterr().out
    assert "| TrackSim.step on m4, car-steps/s |" in table and "grid_sample" in table
    assert "OptionExecutor.act on m4" in table


def test_sample_cars_are_inside_their_tiles():
    tiles = "SLLRLSRRLRLLRSRL"
    state, tile = bench.sample_cars(make_track(tiles), 500, torch.Generator().manual_seed(0))
    ref = RefTrack(tiles)
    for (x, y, _, _), k in zip(state.tolist(), tile.tolist()):
        assert inside(tiles[k], *ref.to_local(k, x, y))
