"""TensorBoard output of a run: namespaced learning curves, lap metrics, the figures and the HParams entry,
read back from the event files with TensorBoard's own ``EventAccumulator``; and the progress lines in the log."""

from __future__ import annotations

import json
import logging

import pytest
from hydra import compose, initialize_config_dir
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from tensorboard.plugins.hparams import plugin_data_pb2

from ta_torch.app import CONF_DIR, run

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


def test_final_metrics_match_results_json(tiny_run):
    results, out, events, _ = tiny_run
    on_disk = json.loads((out / "results.json").read_text())
    assert events.Scalars("flat/lap_steps")[-1].value == on_disk["flat"]["steps"] == results["flat"]["steps"]
    assert events.Scalars("final/hrl_steps")[-1].value == on_disk["hrl"]["steps"]
    assert events.Scalars("final/regret")[-1].value == pytest.approx(on_disk["regret"])
    assert events.Scalars("final/speedup")[-1].value == pytest.approx(on_disk["speedup"], rel=1e-5)


def test_hparams_entry_holds_the_config_and_the_final_metrics(tiny_run):
    _, _, events, _ = tiny_run
    content = events.PluginTagToContent("hparams")
    print("hparams tags:", sorted(content))
    assert {"_hparams_/experiment", "_hparams_/session_start_info", "_hparams_/session_end_info"} <= set(content)
    start = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/session_start_info"]).session_start_info
    assert start.hparams["track.tiles"].string_value == "SSLS"
    assert start.hparams["partition.n_u"].number_value == 1
    experiment = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/experiment"]).experiment
    metrics = {m.name.tag for m in experiment.metric_infos}
    assert {"final/flat_steps", "final/hrl_steps", "final/regret", "final/speedup"} <= metrics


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
    tags = set(events.Tags()["scalars"])
    assert events.Scalars("flat/lap_finished")[-1].value == 0.0
    assert "flat/lap_steps" not in tags and "final/flat_steps" not in tags
    assert events.Scalars("final/flat_finished")[-1].value == 0.0
