"""End to end: the same config gives the same results, bit for bit; NaN values stop the run at their stage.

Each run gets its own library directory, so that both runs learn (a shared one would let the second load the
first's library; that case is tested on its own). ``results.json`` is compared without its timings
(``cpu_s``, ``wall_s`` and ``speedup``, their ratio) and paths; trajectories are compared byte for byte.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import hydra
import pytest
import torch

import ta_torch.app
import ta_torch.learners.settings
from ta_torch.abstract import AbstractQLearning
from ta_torch.learners.result import LowLevelResult

TINY = ["track.tiles=SSLS", "partition=single", "grid.dx=0.25", "grid.dy=0.25", "threads=1", "tensorboard=false",
        "eval.max_steps=300", "abstract=qlearning", "abstract.n_cars=64", "abstract.explore_cars=64", "abstract.explore_steps=200"]
LEARNERS = {
    "qlearning": ["low_level=qlearning", "low_level.n_cars=128", "low_level.n_steps=200"],
    "value_iteration": ["low_level=value_iteration", "low_level.max_sweeps=60"],
}
# timings (and their ratio), where files went, the files' sizes (their metadata record the timings), memory peaks
VOLATILE = {"cpu_s", "wall_s", "speedup", "speedup_end_to_end", "path", "dir", "bytes", "drive_cpu_s",
            "controller_cpu_s", "car_steps_per_s", "warm_up_s", "peak_rss_mib", "rss_before_mib"}


@pytest.fixture(autouse=True)
def restore_threads():
    """``run`` sets torch's thread count (``threads=1``) for the whole process: put it back afterwards."""
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


def compose(overrides: list[str]):
    with hydra.initialize_config_dir(config_dir=ta_torch.app.CONF_DIR, version_base="1.3"):
        return hydra.compose("config", overrides=overrides)


def run(tmp_path: Path, name: str, overrides: list[str], library: str | None = None) -> Path:
    out = tmp_path / name
    cfg = compose(TINY + overrides + [f"library.dir={tmp_path / (library or name) / 'libraries'}"])
    ta_torch.app.run(cfg, out / "run")
    return out / "run"


def stable(obj):
    """``obj`` without the keys that differ between identical runs (timings, paths)."""
    if isinstance(obj, dict):
        return {k: stable(v) for k, v in obj.items() if k not in VOLATILE}
    if isinstance(obj, list):
        return [stable(v) for v in obj]
    return obj


def results(out: Path) -> dict:
    return json.loads((out / "results.json").read_text())


def assert_same_runs(a: Path, b: Path) -> None:
    ra, rb = results(a), results(b)
    assert stable(ra) == stable(rb)
    for policy in ("flat", "hrl"):
        ta, tb = a / "trajectories" / f"{policy}.json", b / "trajectories" / f"{policy}.json"
        assert ta.read_bytes() == tb.read_bytes(), f"{policy} trajectories differ"


@pytest.mark.parametrize("learner", sorted(LEARNERS))
def test_same_config_same_results(tmp_path, learner):
    a = run(tmp_path, "a", LEARNERS[learner])
    b = run(tmp_path, "b", LEARNERS[learner])
    ra = results(a)
    assert ra["hrl"]["library"]["loaded"] is False and results(b)["hrl"]["library"]["loaded"] is False
    assert ra["flat"]["learner"]["name"] == learner
    for policy in ("flat", "hrl"):
        lap = json.loads((a / "trajectories" / f"{policy}.json").read_text())
        assert lap["track"] == "SSLS" and lap["policy"] == policy
        assert len(lap["states"]) == len(lap["actions"]) + 1
        assert lap["steps"] == (len(lap["actions"]) if lap["finished"] else None) == ra[policy]["steps"]
    assert_same_runs(a, b)


def test_loaded_library_gives_the_learned_librarys_lap(tmp_path):
    """A run that loads the library an earlier run saved drives the same hierarchical lap."""
    learner = LEARNERS["value_iteration"] + ["stages.flat=false"]
    a = run(tmp_path, "a", learner)
    b = run(tmp_path, "b", learner, library="a")
    assert results(a)["hrl"]["library"]["loaded"] is False and results(b)["hrl"]["library"]["loaded"] is True
    assert "flat" not in results(b) and "regret" not in results(b) and "speedup" not in results(b)
    assert not (b / "trajectories" / "flat.json").exists()
    assert (a / "trajectories" / "hrl.json").read_bytes() == (b / "trajectories" / "hrl.json").read_bytes()
    ha, hb = stable(results(a)["hrl"]), stable(results(b)["hrl"])
    ha["library"].pop("loaded"), hb["library"].pop("loaded")
    assert ha == hb


def _nan_learn(self, domain, true_values=False, log=None, checkpoint=None):
    q = torch.full((domain.n_goals, domain.n_nodes, 9), float("nan"))
    v_true = torch.full((domain.n_goals, domain.n_nodes), float("nan")) if true_values else None
    return LowLevelResult(q, v_true, {})


def _nan_completion(learn):
    def learn_then_break(self, track, library, model=None, log=lambda *a: None):
        result = learn(self, track, library, model=model, log=log)
        result.policy.completion.view(-1)[0] = math.inf
        return result
    return learn_then_break


@pytest.mark.parametrize(
    ("stage", "overrides", "match"),
    [
        ("flat", ["stages.hrl=false"], r"stage 'flat' produced NaN or infinite values"),
        ("library", ["stages.flat=false"], r"stage 'option library \(S\)' produced NaN or infinite values"),
        ("abstract", ["stages.flat=false"], r"stage 'abstract' produced NaN or infinite values"),
    ],
    ids=["flat", "library", "abstract"],
)
def test_non_finite_values_stop_the_run_at_their_stage(tmp_path, monkeypatch, stage, overrides, match):
    learner = "qlearning"
    if stage == "abstract":
        monkeypatch.setattr(AbstractQLearning, "learn", _nan_completion(AbstractQLearning.learn))
    else:
        monkeypatch.setattr(ta_torch.learners.settings.QLearning, "learn", _nan_learn)
    with pytest.raises(FloatingPointError, match=match):
        run(tmp_path, "nan", LEARNERS[learner] + overrides)
    out = tmp_path / "nan" / "run"
    assert not (out / "results.json").exists()  # no results made of NaN
    libraries = list((tmp_path / "nan" / "libraries").glob("*.safetensors"))
    if stage == "library":
        assert libraries == []  # a NaN library is never saved for later runs to load
    if stage == "abstract":
        assert len(libraries) == 1  # the library itself was fine
