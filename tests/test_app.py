"""The Hydra app: every config composes, and a short end-to-end run writes what SPEC sections 6-7 promise."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from reference_sim import replay_trajectory

from ta_torch.app import CONF_DIR, plan, run, summary
from ta_torch.errors import ConfigError
from ta_torch.evaluate import speedup, speedup_end_to_end
from ta_torch.policy import ControllerSettings
from ta_torch.resume import completed_results

GROUPS = {name: sorted(p.stem for p in (Path(CONF_DIR) / name).glob("*.yaml"))
          for name in ("track", "low_level", "partition", "abstract", "peer", "method")}
TINY = ["grid.dx=0.25", "grid.dy=0.25", "partition=single", "threads=1", "figures=false"]


def _cfg(overrides):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("config", overrides=overrides)


@pytest.mark.parametrize("group,option", [(g, o) for g, opts in GROUPS.items() for o in opts if o != "custom"])
def test_every_config_group_option_composes_and_plans(group, option):
    # method (the peers experiment's rows) is not in the root defaults; a peer agent is built when its stage is on
    extra = {"peer": ["stages.peer=true"]}.get(group, [])
    cfg = _cfg([f"{'+' if group == 'method' else ''}{group}={option}", *extra])
    p = plan(cfg)
    assert p.track.n_tiles >= 1
    assert (p.peer is not None) == bool(cfg.stages.peer)
    if group == "peer":
        assert p.peer.algo == option


def test_custom_track_takes_any_tile_string():
    p = plan(_cfg(["track=custom", "track.tiles=SSRSSRSSSLSS"]))
    assert p.track.tiles == "SSRSSRSSSLSS" and not p.track.closed
    assert plan(_cfg(["track.tiles=SSLSSRSS"])).track.name == "SSLSSRSS"  # not "m1" once the tiles differ


def test_end_to_end_run_writes_results_and_trajectories_that_replay(tmp_path):
    cfg = _cfg(["track.tiles=SSLSSR", f"library.dir={tmp_path / 'lib'}", *TINY])
    results = run(cfg, tmp_path / "run")
    on_disk = json.loads((tmp_path / "run" / "results.json").read_text())
    assert on_disk["track"] == "SSLSSR"
    for stage in ("flat", "hrl"):
        block = on_disk[stage]
        assert {"steps", "finished", "cpu_s", "wall_s"} <= set(block)
        traj = json.loads((tmp_path / "run" / "trajectories" / f"{stage}.json").read_text())
        assert traj["policy"] == stage and traj["track"] == "SSLSSR"
        assert len(traj["states"]) == len(traj["actions"]) + 1
        if traj["finished"]:
            assert traj["steps"] == len(traj["actions"]) == block["steps"]
            assert replay_trajectory(traj) is None
        else:
            assert block["steps"] is None
    assert results["flat"]["finished"] and results["hrl"]["finished"]
    assert on_disk["regret"] == pytest.approx(
        (on_disk["hrl"]["steps"] - on_disk["flat"]["steps"]) / on_disk["hrl"]["steps"])
    assert on_disk["speedup"] == pytest.approx(on_disk["flat"]["cpu_s"] / on_disk["hrl"]["cpu_s"])
    # end to end: the lap controller's CPU counted with the abstract stage's (its own: the lap's is more)
    assert on_disk["speedup_end_to_end"] == pytest.approx(
        on_disk["flat"]["cpu_s"] / (on_disk["hrl"]["cpu_s"] + on_disk["hrl"]["controller_cpu_s"]))
    assert 0 < on_disk["hrl"]["controller_cpu_s"] <= on_disk["hrl"]["drive_cpu_s"]
    assert on_disk["speedup_end_to_end"] < on_disk["speedup"]
    assert on_disk["config"]["track"]["tiles"] == "SSLSSR"
    decisions = on_disk["hrl"]["decisions"]  # every option choice, with its prediction and the steps it took
    assert sum(decisions["steps"]) == on_disk["hrl"]["steps"] and decisions["tile"][0] == 0
    assert set(decisions["tile"]) == set(range(6)) and len(decisions["predicted_steps"]) == len(decisions["tile"])
    assert list((tmp_path / "run" / "tb").glob("events.out.tfevents.*"))


def test_a_switched_off_stage_is_absent(tmp_path):
    cfg = _cfg(["track.tiles=SSS", "stages.hrl=false", "tensorboard=false", *TINY])
    results = run(cfg, tmp_path)
    assert not {"hrl", "regret", "speedup", "speedup_end_to_end"} & set(results)
    assert not (tmp_path / "trajectories" / "hrl.json").exists()


def test_a_run_that_ended_is_not_run_again_for_the_same_config(tmp_path):
    overrides = ["track.tiles=SSS", "stages.hrl=false", "tensorboard=false", *TINY]
    first = run(_cfg(overrides), tmp_path)
    stamp = (tmp_path / "results.json").stat().st_mtime_ns
    again = run(_cfg(overrides), tmp_path)
    assert again["reused"] and "reused" not in first and again["flat"] == first["flat"]
    assert (tmp_path / "results.json").stat().st_mtime_ns == stamp  # the file was not written again
    assert "complete before: not run again" in summary(again, str(tmp_path))
    assert completed_results(tmp_path, _cfg([*overrides, "resume=false"])) is not None  # resume is not the run
    assert completed_results(tmp_path, _cfg([*overrides, "grid.dv=0.2"])) is None  # another config
    assert completed_results(tmp_path / "elsewhere", _cfg(overrides)) is None
    fresh = run(_cfg([*overrides, "resume=false"]), tmp_path)
    assert "reused" not in fresh and (tmp_path / "results.json").stat().st_mtime_ns > stamp
    (tmp_path / "trajectories" / "flat.json").unlink()  # a run with a file missing is not complete
    assert completed_results(tmp_path, _cfg(overrides)) is None
    with pytest.raises(ConfigError, match="resume='maybe'"):
        plan(_cfg([*overrides, "resume=maybe"]))


def test_the_end_of_run_summary_is_short_and_rounded():
    results = {"track": "SSLS", "flat": {"steps": 15, "finished": True, "cpu_s": 1.23456},
               "hrl": {"steps": 19, "finished": True, "cpu_s": 0.031234, "drive_cpu_s": 0.17777},
               "regret": 0.2105263, "speedup": 39.52345, "speedup_end_to_end": 5.93287}
    text = summary(results, "outputs/runs/x")
    assert text.splitlines() == ["ta-torch: SSLS",
                                 "  flat  lap 15 steps, learned in 1.2 s CPU",
                                 "  hrl   lap 19 steps, abstract stage 0.03 s CPU, lap controller 0.18 s CPU",
                                 "  regret 21.1%",
                                 "  speed-up 39.5x (flat CPU / abstract stage CPU)",
                                 "  speed-up end to end 5.9x (flat CPU / (abstract stage CPU + lap controller CPU))",
                                 "  outputs: outputs/runs/x"]
    results["hrl"].update(finished=False, steps=None)
    assert "hrl   lap not finished" in summary(results, "d")
    results["speedup_end_to_end"] = None  # an old results.json, or a controller time missing: no line
    assert "end to end" not in summary(results, "d")


def test_speedup_end_to_end_counts_the_lap_controller():
    flat, hrl = {"cpu_s": 12.0}, {"cpu_s": 0.5, "drive_cpu_s": 1.5}
    assert speedup(hrl, flat) == 24.0 and speedup_end_to_end(hrl, flat) == 6.0
    assert speedup_end_to_end({"cpu_s": 0.5}, flat) is None  # no controller time recorded
    assert speedup_end_to_end(hrl, None) is None and speedup_end_to_end(None, flat) is None
    assert speedup_end_to_end({"cpu_s": 0.0, "drive_cpu_s": 0.0}, flat) is None
    assert speedup_end_to_end({"cpu_s": 0.0, "drive_cpu_s": 2.0}, flat) == 6.0
    # the controller's own CPU time where recorded, not the whole lap's
    assert speedup_end_to_end({"cpu_s": 0.5, "drive_cpu_s": 9.0, "controller_cpu_s": 1.5}, flat) == 6.0


def test_transfer_reuses_the_library_without_relearning(tmp_path):
    lib = f"library.dir={tmp_path / 'lib'}"
    first = run(_cfg(["track.tiles=SSLS", "stages.flat=false", "tensorboard=false", lib, *TINY]), tmp_path / "a")
    assert first["hrl"]["library"]["loaded"] is False
    second = run(_cfg(["track.tiles=SRSSRS", "stages.flat=false", "tensorboard=false", lib, *TINY]), tmp_path / "b")
    assert second["hrl"]["library"]["loaded"] is True
    assert second["hrl"]["library"]["path"] == first["hrl"]["library"]["path"]
    assert second["hrl"]["finished"]


# method: (stages flat, hrl, peer), flat learner, abstract learner (None: no HRL stage), peer agent
METHODS = {"flat": ((True, False, False), "ValueIteration", None, None),
           "flat_qlearning": ((True, False, False), "QLearning", None, None),
           "dp": ((False, True, False), "ValueIteration", "AbstractDP", None),
           "dp_simulated": ((False, True, False), "ValueIteration", "AbstractDP", None),
           "dp_entry": ((False, True, False), "ValueIteration", "AbstractDP", None),
           "qlearning": ((False, True, False), "ValueIteration", "AbstractQLearning", None),
           "dqn": ((False, False, True), "ValueIteration", None, "dqn"),
           "ppo": ((False, False, True), "ValueIteration", None, "ppo")}


def test_the_method_group_is_the_merged_one():
    assert sorted(p.stem for p in (Path(CONF_DIR) / "method").glob("*.yaml")) == sorted(METHODS)


@pytest.mark.parametrize("method", sorted(p.stem for p in (Path(CONF_DIR) / "method").glob("*.yaml")))
def test_every_method_composes_and_plans(method):
    cfg = _cfg([f"+method={method}"])
    p = plan(cfg)
    stages, learner, abstract, peer = METHODS[method]
    assert (cfg.stages.flat, cfg.stages.hrl, cfg.stages.peer) == stages
    assert type(p.low_level).__name__ == learner
    assert (None if p.abstract is None else type(p.abstract).__name__) == abstract
    assert (None if p.peer is None else p.peer.algo) == peer
    if method == "dp_simulated":
        assert p.abstract.precompute is False
    if method == "dp_entry":
        assert p.abstract.values == "entry" and p.controller == ControllerSettings.argmin()
