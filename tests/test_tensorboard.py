"""TensorBoard output of a run: namespaced learning curves, lap metrics, the figures and the HParams entry,
read back from the event files with TensorBoard's own ``EventAccumulator``; and the progress lines in the log."""

from __future__ import annotations

import json
import logging

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import OmegaConf, open_dict
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from tensorboard.plugins.hparams import plugin_data_pb2

from ta_torch.abstract.qlearning import CURVE_STEPS
from ta_torch.app import CONF_DIR, run
from ta_torch.tb import HPARAMS_RUN, METRICS, Board, job_hparams, method_label

TINY = ["track.tiles=SSLS", "partition=single", "grid.dx=0.25", "grid.dy=0.25", "threads=1", "tensorboard=true",
        "figures=true", "progress.every_s=0.01"]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """One tiny run (flat + HRL, library learned fresh), its output directory and its log records."""
    tmp = tmp_path_factory.mktemp("tb")
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("config", overrides=[*TINY, f"library.dir={tmp / 'lib'}"])
    records: list[logging.LogRecord] = []
    handler = logging.Handler()
    handler.emit = records.append
    logger = logging.getLogger("ta_torch.progress")
    logger.addHandler(handler)
    level = logger.level
    logger.setLevel(logging.INFO)
    try:
        results = run(cfg, tmp / "run")
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)
    events = EventAccumulator(str(tmp / "run" / "tb"), size_guidance={"scalars": 0, "images": 0, "tensors": 0})
    events.Reload()
    return results, tmp / "run", events, records


def test_learning_curves_are_namespaced_by_stage(tiny_run):
    _, _, events, _ = tiny_run
    scalars = set(events.Tags()["scalars"])
    print("scalar tags:", sorted(scalars))
    assert {"flat/vi/max_delta", "flat/vi/sweeps", "flat/lap_steps", "hrl/lap_steps"} <= scalars
    assert {"library/options_S/vi/max_delta", "library/options_L/vi/max_delta"} <= scalars
    assert all("/" in tag for tag in scalars)  # every tag has a namespace
    curve = events.Scalars("flat/vi/max_delta")
    assert len(curve) > 1 and [e.step for e in curve] == sorted(e.step for e in curve)


def session(tb_dir):
    """The HParams session of a run (its ``tb/hparams`` run): ``(experiment, session start info, accumulator)``."""
    events = EventAccumulator(str(tb_dir / HPARAMS_RUN), size_guidance={"scalars": 0, "tensors": 0})
    events.Reload()
    content = events.PluginTagToContent("hparams")
    assert {"_hparams_/experiment", "_hparams_/session_start_info", "_hparams_/session_end_info"} <= set(content)
    experiment = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/experiment"]).experiment
    start = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/session_start_info"]).session_start_info
    return experiment, start, events


def test_final_metrics_match_results_json(tiny_run):
    results, out, events, _ = tiny_run
    on_disk = json.loads((out / "results.json").read_text())
    assert events.Scalars("flat/lap_steps")[-1].value == on_disk["flat"]["steps"] == results["flat"]["steps"]
    _, _, final = session(out / "tb")
    assert final.Scalars("final/hrl_steps")[-1].value == on_disk["hrl"]["steps"]
    assert final.Scalars("final/regret")[-1].value == pytest.approx(on_disk["regret"])
    assert final.Scalars("final/speedup")[-1].value == pytest.approx(on_disk["speedup"], rel=1e-5)
    assert final.Scalars("final/speedup_end_to_end")[-1].value == pytest.approx(on_disk["speedup_end_to_end"],
                                                                                rel=1e-5)
    # the one-value metrics are in the HParams run only, not among the learning curves
    assert not any(tag.startswith("final/") for tag in events.Tags()["scalars"])


def test_hparams_of_a_run_outside_hydra_are_its_method_seed_and_track(tiny_run):
    _, out, _, _ = tiny_run
    experiment, start, _ = session(out / "tb")
    print("hparams:", dict(start.hparams))
    assert start.hparams["method"].string_value == "flat+dp"  # the default config: flat baseline and the DP
    assert start.hparams["seed"].number_value == 0
    assert start.hparams["track"].string_value == "SSLS"
    assert set(start.hparams) == {info.name for info in experiment.hparam_infos} == {"method", "seed", "track"}
    assert not any(info.differs for info in experiment.hparam_infos)
    assert [m.name.tag for m in experiment.metric_infos] == list(METRICS)


def test_hparams_of_a_hydra_job_are_its_overrides_and_method_with_the_sweeps_domains(tmp_path):
    """A job of ``ta-torch -m track.tiles=SSLS grid.dx=0.25 +method=flat,dp seed=0,1 library.dir=...`` and the
    sweep's ``seed: 0,1,2`` of ``hydra.sweeper.params`` (overridden by the command line) as Hydra sets them up."""
    sweep_dir, job = tmp_path / "sweep", "1_+method=dp,seed=1"
    task = ["track.tiles=SSLS", "grid.dx=0.25", "+method=dp", "seed=1", f"library.dir={tmp_path / 'lib'}"]
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        full = compose("config", overrides=task, return_hydra_config=True)
    with open_dict(full):
        full.hydra.runtime.output_dir = str(sweep_dir / job)
        full.hydra.mode = RunMode.MULTIRUN
        full.hydra.sweeper.params = {"seed": "0,1,2"}
    sweep_dir.mkdir()
    OmegaConf.save({"hydra": {"sweeper": {"params": {"seed": "0,1,2"}}, "overrides": {"task": [
        "track.tiles=SSLS", "grid.dx=0.25", "+method=flat,dp", "seed=0,1", f"library.dir={tmp_path / 'lib'}"]}}},
        sweep_dir / "multirun.yaml")
    cfg = OmegaConf.masked_copy(full, [k for k in full if k != "hydra"])
    HydraConfig.instance().set_config(full)
    try:
        hparams, domains = job_hparams(cfg, sweep_dir / job)
        assert job_hparams(cfg, tmp_path / "elsewhere") == ({"method": "dp", "seed": 1, "track": "SSLS"}, {})  # not this job
    finally:
        HydraConfig.instance().cfg = None
    assert hparams == {"track.tiles": "SSLS", "grid.dx": 0.25, "method": "dp", "seed": 1}  # no library.dir
    assert domains == {"method": ["flat", "dp"], "seed": [0, 1]}
    with Board(tmp_path / "run") as board:
        board.final({"hrl": {"steps": 19, "finished": True, "cpu_s": 0.5}}, hparams, domains)
    experiment, start, final = session(tmp_path / "run" / "tb")
    infos = {info.name: info for info in experiment.hparam_infos}
    assert {name for name, info in infos.items() if info.differs} == {"method", "seed"}
    assert [v.string_value for v in infos["method"].domain_discrete.values] == ["flat", "dp"]
    assert [v.number_value for v in infos["seed"].domain_discrete.values] == [0, 1]
    assert not infos["grid.dx"].HasField("domain_discrete")  # a constant: no domain (it would filter other runs)
    assert start.hparams["method"].string_value == "dp" and start.hparams["seed"].number_value == 1
    assert [m.name.tag for m in experiment.metric_infos] == list(METRICS)
    assert set(final.Tags()["scalars"]) == {"final/hrl_steps", "final/hrl_cpu_s", "final/hrl_finished"}


def test_method_label_names_the_method_group_a_config_runs():
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        labels = {m: method_label(compose("config", overrides=[f"+method={m}"]))
                  for m in ("flat", "flat_qlearning", "dp", "dp_simulated", "qlearning", "dqn", "ppo")}
        default = method_label(compose("config"))
    assert labels == {m: m for m in labels} and default == "flat+dp"


def test_figures_are_written_and_logged(tiny_run):
    _, out, events, _ = tiny_run
    assert {"figures/regions", "figures/laps", "figures/options"} <= set(events.Tags()["images"])
    image = events.Images("figures/laps")[-1]
    assert image.width > 100 and image.height > 100
    for name in ("regions", "laps", "options"):
        assert (out / "figures" / f"{name}.png").stat().st_size > 5_000


def test_progress_lines_name_the_stage_and_are_single_lines(tiny_run):
    _, _, _, records = tiny_run
    lines = [r.getMessage() for r in records]
    print("\n".join(lines[:5]))
    assert any(line.startswith("flat: elapsed") and "vi/max_delta" in line for line in lines)
    assert all("\r" not in line and "\n" not in line for line in lines)


def test_an_unfinished_lap_is_never_logged_as_a_number_of_steps(tmp_path):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("config", overrides=[*TINY, "stages.hrl=false", "figures=false", "eval.max_steps=3"])
    results = run(cfg, tmp_path)
    assert results["flat"]["finished"] is False and results["flat"]["steps"] is None
    events = EventAccumulator(str(tmp_path / "tb"), size_guidance={"scalars": 0})
    events.Reload()
    assert events.Scalars("flat/lap_finished")[-1].value == 0.0
    assert "flat/lap_steps" not in events.Tags()["scalars"]
    experiment, _, final = session(tmp_path / "tb")
    assert final.Scalars("final/flat_finished")[-1].value == 0.0
    assert "final/flat_steps" not in final.Tags()["scalars"]  # declared (an empty cell), never written
    assert [m.name.tag for m in experiment.metric_infos] == list(METRICS)  # as the flat + HRL run declares them


def test_algorithm_one_draws_a_learning_curve_on_a_tiny_track(tiny_run, tmp_path):
    """Algorithm 1 (a few dozen batched steps here: a short exploration) logs a point at every one of its first
    CURVE_STEPS steps."""
    _, out, _, _ = tiny_run
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("config", overrides=[*TINY, "+method=qlearning", "figures=false", "abstract.explore_steps=20",
                                           f"library.dir={out.parent / 'lib'}"])
    results = run(cfg, tmp_path)
    n = results["hrl"]["abstract"]["batched_steps"]
    events = EventAccumulator(str(tmp_path / "tb"), size_guidance={"scalars": 0})
    events.Reload()
    curve = events.Scalars("abstract/finishes")
    print("batched steps:", n, "points:", len(curve))
    assert 10 <= n < CURVE_STEPS  # a run the old cadence (every 100th step) drew no point of
    assert [e.step for e in curve] == list(range(1, n + 1))
    assert [e.step for e in events.Scalars("abstract/car_steps_per_s")] == list(range(1, n + 1))
    assert curve[-1].value == results["hrl"]["abstract"]["finishes"]


def test_a_deferred_callback_writes_its_points_at_flush(tmp_path):
    """A timed stage's callback (``defer=True``) keeps its points in memory; ``flush`` writes them, in order."""
    with Board(tmp_path) as board:
        log = board.scalar_fn("abstract", defer=True)
        for step in range(1, 4):
            log("finishes", 10.0 * step, step)
        log("finishes", None, 4)  # no value: no point
        assert board.pending == [("abstract/finishes", 10.0 * s, s) for s in range(1, 4)]
        board.flush()
        assert board.pending == []
    events = EventAccumulator(str(tmp_path / "tb"), size_guidance={"scalars": 0})
    events.Reload()
    assert [(e.step, e.value) for e in events.Scalars("abstract/finishes")] == [(1, 10.0), (2, 20.0), (3, 30.0)]
