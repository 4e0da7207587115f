"""The Python API: its defaults are the CLI's, its lap is the CLI's lap, and the README's example runs as written."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from hydra.utils import instantiate

import ta_torch
from ta_torch import api, experiment, stages
from ta_torch.random_tracks import random_tiles
from ta_torch.track import TrackError

ROOT = Path(__file__).resolve().parents[1]
# a small m2 run: coarse grid, 3x3x2 goal cells; the controller, abstract learner and everything else at defaults
SMALL = ["grid.dx=0.25", "grid.dy=0.25", "partition=c3", "threads=1", "figures=false", "tensorboard=false"]


def test_the_api_defaults_are_the_clis_defaults():
    cfg = api.compose([])
    assert api.GridSpacing() == api.GridSpacing(**cfg.grid)
    assert api.PseudoReward() == api.PseudoReward(**cfg.pseudo_reward)
    assert api.Partition() == instantiate(cfg.partition)
    assert api.ValueIteration() == instantiate(cfg.low_level)
    assert api.AbstractDP() == instantiate(cfg.abstract)
    assert api.ControllerSettings() == api.ControllerSettings(**cfg.controller)
    assert stages.MAX_STEPS == cfg.eval.max_steps
    assert api.DEFAULT_LIBRARY_DIR == cfg.library.dir
    qcfg = api.compose(["abstract=qlearning", "low_level=qlearning"])
    assert api.AbstractQLearning() == instantiate(qcfg.abstract)
    assert api.QLearning() == instantiate(qcfg.low_level)


def test_the_package_exports_its_api_lazily():
    assert isinstance(ta_torch.__version__, str) and ta_torch.__version__
    assert set(ta_torch.__all__) == {*api.__all__, "__version__"}  # the package exports exactly the API
    for name in ta_torch.__all__:
        assert getattr(ta_torch, name) is not None, name
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        ta_torch.nope  # noqa: B018
    out = subprocess.run([sys.executable, "-c", "import sys, ta_torch; print('torch' in sys.modules)"],
                         capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"  # `import ta_torch` alone loads neither torch nor Hydra


@pytest.mark.parametrize("spec", ["m3", "SSLSSRSS", "track"])
def test_track_overrides_select_the_same_track(spec):
    track = api.random_track(12, seed=3) if spec == "track" else spec
    planned = experiment.plan(api.compose(api.track_overrides(track))).track
    want = track if isinstance(track, api.Track) else (api.standard_track(spec) if spec == "m3" else
                                                       api.make_track(spec))
    assert (planned.tiles, planned.start, planned.closed) == (want.tiles, want.start, want.closed)


def test_random_track_is_the_configs_random_track():
    track = api.random_track(24, seed=5, closed=True)
    assert track.tiles == random_tiles(24, 5, True) and track.closed and track.name == "random_24_5"
    cfg = api.compose(["track=random", "track.n_tiles=24", "track.seed=5", "track.closed=true"])
    assert experiment.plan(cfg).track.name == track.name


def test_a_bad_tile_string_is_refused_before_any_work():
    with pytest.raises(TrackError, match="tile 2 is 'X'"):
        api.run_track("SSXSS")


def test_the_m2_lap_from_python_is_the_clis_lap(tmp_path):
    """``ta-torch track=m2`` and the API with the same settings drive the same laps, state for state."""
    libraries = tmp_path / "libraries"
    cli = subprocess.run([sys.executable, "-m", "ta_torch.app", "track=m2", *SMALL, f"library.dir={libraries}",
                          f"hydra.run.dir={tmp_path / 'cli'}", "checkpoint.enabled=false"],
                         capture_output=True, text=True, cwd=tmp_path, check=False)
    assert cli.returncode == 0, cli.stderr[-2000:]
    cfg = api.compose(["track=m2", *SMALL])
    spacing, partition = api.GridSpacing(**cfg.grid), instantiate(cfg.partition)
    track = api.standard_track("m2")
    library = api.obtain_library(libraries, spacing, partition)  # the CLI's file, loaded
    assert library.path is not None and library.path.parent == libraries
    laps = {"flat": api.flat_lap(api.learn_flat(track, spacing)),
            "hrl": api.hrl_lap(api.learn_abstract(track, library))}
    for stage, lap in laps.items():
        on_disk = json.loads((tmp_path / "cli" / "trajectories" / f"{stage}.json").read_text())
        assert on_disk["finished"] and lap.finished
        assert lap.to_json() == on_disk, stage


def _readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    found = re.search(r"```python\n(.*?)```", text, re.DOTALL)
    assert found, "README.md has no ```python block"
    return found.group(1)


def test_the_readme_example_is_short_and_uses_the_api():
    code = _readme_example()
    assert len(code.strip().splitlines()) <= 15
    assert "import ta_torch" in code


@pytest.mark.slow
def test_the_readme_example_runs_as_written_from_an_empty_directory(tmp_path):
    """The README's Python example, run as a script in an empty directory: it learns the default library there."""
    script = tmp_path / "example.py"
    script.write_text(_readme_example())
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, cwd=tmp_path, timeout=1500, check=False)
    assert out.returncode == 0, out.stderr[-3000:]
    flat_steps, hrl_steps = (int(v) for v in out.stdout.split()[:2])
    assert 0 < flat_steps and 0 < hrl_steps <= 1.1 * flat_steps  # m2: the hierarchy within 10% of the flat lap
    assert (tmp_path / "outputs" / "api_m2" / "results.json").is_file()
