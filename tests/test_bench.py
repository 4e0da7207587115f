"""Smoke test of ``python -m ta_torch.bench``: tiny sizes, no compile, the JSON keys; never asserts on speed."""

from __future__ import annotations

import json

import pytest
import torch

from ta_torch import bench, bench_tables, fused
from ta_torch.reference import RefTrack, inside
from ta_torch.track import make_track


def test_bench_value_iteration_rows():
    """The ``vi`` section times both sweep orders on both option sets and a flat track, and their values agree."""
    from ta_torch.domain import GridSpacing

    out = bench.bench_vi((2, 1, 1), "m1", GridSpacing(dx=0.125, dy=0.125))
    assert [row["domain"] for row in out["results"]] == ["options S, 2x1x1", "options L, 2x1x1", "flat, m1"]
    for row in out["results"]:
        assert row["default_cpu_s"] > 0 and row["ratio"] == row["format2_cpu_s"] / row["default_cpu_s"]
        assert 0 < row["default_sweeps"] <= row["format2_sweeps"] and row["max_abs_diff"] < 0.01
    assert "| options L, 2x1x1 |" in bench_tables.markdown({"vi": out})


def test_bench_quick_smoke(tmp_path, capsys):
    out = tmp_path / "bench.json"
    argv = ["--quick", "--no-compile", "--sizes", "1,64", "--scalar-steps", "50", "--queries", "128",
            "--target-s", "0.001", "--envs", "16", "--a1-cars", "32", "--a1-steps", "4", "--option-cars", "256",
            "--option-goals", "2", "--decisions", "2", "--out", str(out),
            "--only", ",".join(name for name in bench.SECTIONS if name != "vi")]  # vi: its own test, on a coarse grid
    results = bench.main(argv)
    assert json.loads(out.read_text()) == json.loads(json.dumps(results))
    assert set(results) == {"meta", "sim", "scalar", "ratio", "interpolation", "algorithm1", "envs", "qlearning",
                            "options", "controller"}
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
    a1 = results["algorithm1"]
    assert a1["n"] == 32 and a1["library"] == "random 1x1x1" and a1["car_steps"] == 32 * 4
    assert a1["algorithm1_torch_car_steps_per_s"] > 0 and a1["compiled"] == fused.available()
    assert a1["algorithm1_car_steps_per_s"] > 0 and a1["ratio"] == a1["algorithm1_car_steps_per_s"] / a1[
        "sim_car_steps_per_s"]
    envs = results["envs"]
    assert envs["n"] == 16 and envs["track"] == "m4" and envs["vector_env_steps_per_s"] > 0
    assert envs["ratio"] == envs["vector_env_steps_per_s"] / envs["sync_vector_env_steps_per_s"]
    ql = results["qlearning"]["results"]
    assert [row["bootstrap"] for row in ql] == ["nodes", "actions"]
    for row in ql:
        assert row["goals"] == 4 and row["steps"] >= 1 and row["transitions_per_s"] > 0
    opts = results["options"]
    assert opts["n"] == 256 and opts["goals"] == 2 and opts["same_actions"] is True  # one policy, two forms
    assert opts["successor_car_steps_per_s"] > 0 and opts["action_costs_car_steps_per_s"] > 0
    ctl = results["controller"]  # the lap controller per tile entry at each look-ahead, as ratios within the run
    assert ctl["track"] == "m4" and ctl["library"] == "random 2x2x1" and ctl["decisions"] == 2
    assert [row["lookahead"] for row in ctl["results"]] == [0, 1, 2, 3]
    base = ctl["results"][0]["cpu_s_per_decision"]
    for row in ctl["results"]:
        assert row["cpu_s_per_decision"] >= 0
        assert row["ratio"] == (row["cpu_s_per_decision"] / base if base > 0 else None)
    table = capsys.readouterr().out
    assert "| HRL lap controller on m4, random 2x2x1 library," in table and "| controller.lookahead=3 |" in table
    assert "| bootstrap=nodes, starts=nodes | 4 |" in table
    assert "| TrackSim.step on m4, car-steps/s |" in table and "grid_sample" in table
    assert "| gymnasium.vector.SyncVectorEnv (make_vec, sync) |" in table
    compiled = " (compiled path, numba)" if a1["compiled"] else ""
    assert f"| AbstractQLearning.learn, explore phase{compiled} | 32 |" in table
    assert "| the same on its torch path (fused.disabled) | 32 |" in table
    assert "OptionExecutor.act on m4" in table


def test_bench_only_runs_the_sections_asked_for(tmp_path, capsys):
    results = bench.main(["--quick", "--only", "envs", "--envs", "8", "--target-s", "0.001",
                          "--out", str(tmp_path / "b.json")])
    assert set(results) == {"meta", "envs"} and results["meta"]["sections"] == ["envs"]
    assert "TrackSim" not in capsys.readouterr().out
    with pytest.raises(SystemExit, match="unknown section 'gpu'"):
        bench.main(["--only", "gpu", "--out", str(tmp_path / "c.json")])
    with pytest.raises(SystemExit, match="--decisions must be 1 or more tile entries; got 0"):
        bench.main(["--only", "controller", "--decisions", "0", "--out", str(tmp_path / "c.json")])
    quick = ["--quick", "--no-compile", "--sizes", "8", "--target-s", "0.001", "--envs", "8", "--a1-cars", "16",
             "--a1-steps", "2"]
    results = bench.main([*quick, "--only", "sim,envs,algorithm1", "--out", str(tmp_path / "d.json")])
    assert set(results) == {"meta", "sim", "envs", "algorithm1"}
    assert results["meta"]["sections"] == ["sim", "envs", "algorithm1"]
    results = bench.main([*quick, "--only", "sim,algorithm1", "--no-algorithm1", "--out", str(tmp_path / "e.json")])
    assert set(results) == {"meta", "sim"} and results["meta"]["sections"] == ["sim"]


@pytest.mark.parametrize("along", [1.0, 0.2])
def test_sample_cars_are_inside_their_tiles(along):
    tiles = "SLLRLSRRLRLLRSRL"
    state, tile = bench.sample_cars(make_track(tiles), 500, torch.Generator().manual_seed(0), along=along)
    ref = RefTrack(tiles)
    furthest = 0.0
    for (x, y, _, _), k in zip(state.tolist(), tile.tolist()):
        lx, ly = ref.to_local(k, x, y)
        assert inside(tiles[k], lx, ly)
        if tiles[k] == "S":  # a straight runs from its entry edge at x = 0 to its exit at x = 1
            furthest = max(furthest, lx)
    assert along - 0.05 < furthest <= along  # the controller rows' cars: just past their tile's entry
