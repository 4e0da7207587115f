"""A run killed part-way resumes from its checkpoint and ends exactly as an uninterrupted run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

COMMON = ["track.tiles=SSLSSRS", "grid.dx=0.125", "grid.dy=0.125", "stages.hrl=false", "tensorboard=false",
          "figures=false", "threads=1", "progress.every_s=0"]
LEARNERS = {
    "qlearning": ["low_level=qlearning", "low_level.n_cars=512", "low_level.steps_per_tile=50",
                  "low_level.n_steps=500"],
    "value_iteration": ["low_level=value_iteration"],
}


def _command(run_dir: Path, ckpt: Path, extra: list[str]) -> list[str]:
    return [sys.executable, "-m", "ta_torch.app", *COMMON, *extra, f"hydra.run.dir={run_dir}",
            f"checkpoint.dir={ckpt}", "checkpoint.every_s=0"]


def _result(run_dir: Path) -> tuple[dict, dict]:
    results = json.loads((run_dir / "results.json").read_text())
    trajectory = json.loads((run_dir / "trajectories" / "flat.json").read_text())
    return results, trajectory


@pytest.mark.slow
@pytest.mark.parametrize("learner", sorted(LEARNERS))
def test_killed_run_resumes_to_the_same_result(tmp_path, learner):
    extra = LEARNERS[learner]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    straight = tmp_path / "straight"
    subprocess.run(_command(straight, tmp_path / "ckpt-straight", [*extra, "checkpoint.enabled=false"]),
                   check=True, env=env, capture_output=True)
    ckpt, run_dir = tmp_path / "ckpt", tmp_path / "killed"
    proc = subprocess.Popen(_command(run_dir, ckpt, extra), env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not list(ckpt.glob("flat-*.safetensors")) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)  # let it get further than its first checkpoint
    assert proc.poll() is None, "the run ended before it could be killed; make it longer"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert list(ckpt.glob("flat-*.safetensors")), "a checkpoint is left after the kill"
    assert not (run_dir / "results.json").exists()
    subprocess.run(_command(run_dir, ckpt, extra), check=True, env=env, capture_output=True)
    resumed, resumed_lap = _result(run_dir)
    expected, expected_lap = _result(straight)
    assert resumed_lap == expected_lap
    assert resumed["flat"]["steps"] == expected["flat"]["steps"]
    assert resumed["flat"]["resumed_at"] > 0  # it went on from the checkpoint, not from the start
    if learner == "value_iteration":
        assert resumed["flat"]["sweeps"] == expected["flat"]["sweeps"]
    assert not list(ckpt.glob("flat-*.safetensors")), "the checkpoint is removed when the stage ends"
