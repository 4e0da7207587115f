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


# ---- value iteration interrupted in-process (fast) ----

class _Interrupt(Exception):
    pass


def _vi_run(track, spacing, checkpoint, stop_at=None):
    """Flat value iteration on ``track``; raises ``_Interrupt`` from its learning-curve callback at sweep
    ``stop_at`` (the callback runs before the sweep's checkpoint, so the file holds the sweeps before it)."""
    from ta_torch.stages import learn_flat

    def log(tag, value, step):
        if stop_at is not None and tag == "vi/max_delta" and step == stop_at:
            raise _Interrupt

    return learn_flat(track, spacing, log=log, checkpoint=checkpoint)


def test_value_iteration_interrupted_mid_block_resumes_bit_for_bit(tmp_path):
    import torch

    from ta_torch.checkpoint import Checkpoint
    from ta_torch.domain import GridSpacing
    from ta_torch.track import make_track

    track, spacing = make_track("SSS"), GridSpacing(dx=0.25, dy=0.25)
    straight = _vi_run(track, spacing, None)
    block_sweeps = straight.stats["sweeps"] - straight.stats["max_block_sweeps"]
    stop = straight.stats["sweeps"] - 2  # inside the last block, not at its first sweep: a resumed block
    assert straight.stats["max_block_sweeps"] > 4 and stop > block_sweeps, "the track must have a long last block"
    ckpt = Checkpoint(tmp_path / "flat.safetensors", every_s=0.0, key="k")
    with pytest.raises(_Interrupt):
        _vi_run(track, spacing, ckpt, stop_at=stop)
    assert ckpt.path.exists()
    resumed = _vi_run(track, spacing, Checkpoint(ckpt.path, every_s=0.0, key="k"))
    assert resumed.stats["resumed_at"] == stop - 1  # it went on from the checkpoint, not from the start
    for key in ("sweeps", "max_block_sweeps", "capped_nodes"):
        assert resumed.stats[key] == straight.stats[key], key
    assert torch.equal(resumed.q, straight.q)
    assert not ckpt.path.exists(), "the checkpoint is removed when the stage ends"


def test_resume_false_starts_afresh_from_an_existing_checkpoint(tmp_path):
    from ta_torch.checkpoint import Checkpoint
    from ta_torch.domain import GridSpacing
    from ta_torch.track import make_track

    track, spacing = make_track("SSS"), GridSpacing(dx=0.25, dy=0.25)
    ckpt = Checkpoint(tmp_path / "flat.safetensors", every_s=0.0, key="k")
    with pytest.raises(_Interrupt):
        _vi_run(track, spacing, ckpt, stop_at=5)
    fresh = _vi_run(track, spacing, Checkpoint(ckpt.path, every_s=0.0, key="k", resume=False))
    assert fresh.stats["resumed_at"] == 0


# ---- a sweep killed part-way and run again ----

SWEEP = ["-m", "track.tiles=SSS", "grid.dx=0.125", "grid.dy=0.125", "stages.hrl=false", "figures=false", "threads=1",
         "progress.every_s=0", "seed=0,1,2"]


def _job_files(job: Path) -> dict[str, tuple[int, bytes]]:
    """A job's own outputs (not Hydra's ``.hydra/`` record or its appended log) with their mtimes and bytes."""
    return {str(f.relative_to(job)): (f.stat().st_mtime_ns, f.read_bytes()) for f in sorted(job.rglob("*"))
            if f.is_file() and ".hydra" not in f.parts and f.suffix != ".log"}


@pytest.mark.slow
def test_a_killed_sweep_run_again_runs_only_the_jobs_that_had_not_ended(tmp_path):
    sweep = tmp_path / "sweep"
    command = [sys.executable, "-m", "ta_torch.app", *SWEEP, f"hydra.sweep.dir={sweep}",
               f"checkpoint.dir={tmp_path / 'ckpt'}"]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    with open(tmp_path / "killed.log", "w") as out:
        proc = subprocess.Popen(command, cwd=tmp_path, env=env, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True)
    deadline = time.monotonic() + 180
    while not list(sweep.glob("*/results.json")) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert proc.poll() is None, (tmp_path / "killed.log").read_text()[-2000:]
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    ended = sorted(f.parent for f in sweep.glob("*/results.json"))
    assert 1 <= len(ended) < 3, "the sweep must be killed after its first job and before its last"
    before = {job.name: _job_files(job) for job in ended}

    rerun = subprocess.run(command, check=False, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    jobs = sorted(f.parent for f in sweep.glob("*/results.json"))
    assert len(jobs) == 3  # every job ended
    for name, files in before.items():  # the jobs that had ended were not run again: their files untouched
        assert _job_files(sweep / name) == files, name
    assert (rerun.stdout + rerun.stderr).count("not run again") == 2 * len(ended)  # the log line and the summary
    for job in jobs:
        results = json.loads((job / "results.json").read_text())
        assert results["flat"]["finished"] and (job / "trajectories" / "flat.json").exists()
    assert (sweep / "report_transfer.md").exists()  # a plain sweep writes its report
