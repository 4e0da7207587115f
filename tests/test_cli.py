"""The ``ta-torch`` command as a user meets it: known user errors print one line and exit 2, and a built wheel
installed into a fresh virtual environment runs from a directory outside the checkout."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from ta_torch.errors import ConfigError, exit_on_user_error

ROOT = Path(__file__).resolve().parents[1]
TINY = ["grid.dx=0.25", "grid.dy=0.25", "partition=single", "threads=1", "figures=false", "tensorboard=false"]


def _console_script() -> str:
    """The ``ta-torch`` entry point of the environment running the tests."""
    script = Path(sys.executable).with_name("ta-torch")
    return str(script) if script.exists() else shutil.which("ta-torch")


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("track.tiles=SSXSS", "track.tiles: tile 2 is 'X', an unknown tile letter"),
        ("track.tiles=''", "track.tiles must be a non-empty string of S, L, R; got ''"),
        ("track.tiles=LLLLLL", "tile 4 ('L') overlaps tile 0 ('L')"),
        ("partition.n_u=0", "partition.n_u must be a positive integer (1, 2, ...); got 0"),
    ],
)
def test_a_user_error_prints_one_line_and_exits_2(tmp_path, override, message):
    out = subprocess.run([_console_script(), override, f"hydra.run.dir={tmp_path / 'run'}"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=120, check=False)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ta-torch: error: "), out.stderr
    assert message in lines[0]
    assert "Traceback" not in out.stderr and "HYDRA_FULL_ERROR" not in out.stderr
    assert not (tmp_path / "run" / "results.json").exists()


def test_only_user_errors_become_one_line(capsys):
    def bad_config():
        raise ConfigError("grid.dx must be a positive number; got 0")

    with pytest.raises(SystemExit) as exited:
        exit_on_user_error(bad_config)
    assert exited.value.code == 2
    assert capsys.readouterr().err == "ta-torch: error: grid.dx must be a positive number; got 0\n"

    def bug():
        raise KeyError("a bug")

    with pytest.raises(KeyError):  # a bug is not caught: Hydra reports it with its traceback
        exit_on_user_error(bug)
    assert capsys.readouterr().err == ""


@pytest.mark.slow
def test_a_wheel_installed_in_a_fresh_venv_runs_from_another_directory(tmp_path):
    src, dist = tmp_path / "src", tmp_path / "dist"  # a copy: building in the checkout would leave build/ there
    src.mkdir()
    for name in ("pyproject.toml", "README.md", "ta_torch", "conf"):
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy(ROOT / name, src / name)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(dist), str(src)], check=True,
                   timeout=600)
    wheel = next(dist.glob("ta_torch-*.whl"))
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    python = venv / "bin" / "python"
    # the fresh venv sees this environment's dependencies (torch, hydra, ...) through a .pth line, but not its
    # ta_torch: a path listed in a .pth file is only appended to sys.path, its own .pth files (an editable install's
    # finder) are not run
    site = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          check=True, capture_output=True, text=True).stdout.strip()
    Path(site, "parent_env.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run([str(python), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)], check=True,
                   timeout=300)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    where = subprocess.run([str(python), "-c", "import ta_torch.config as c; print(c.CONF_DIR)"], cwd=elsewhere,
                           check=True, capture_output=True, text=True).stdout.strip()
    assert Path(where).is_relative_to(venv) and Path(where, "config.yaml").exists(), where
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    run_dir = elsewhere / "run"
    out = subprocess.run([str(venv / "bin" / "ta-torch"), "track=m1", "stages.hrl=false", *TINY,
                          f"hydra.run.dir={run_dir}"], cwd=elsewhere, env=env, capture_output=True, text=True,
                         timeout=600, check=False)
    assert out.returncode == 0, out.stderr[-3000:]
    results = json.loads((run_dir / "results.json").read_text())
    assert results["track"] == "SSSLSSSS" and results["flat"]["finished"] and "hrl" not in results
