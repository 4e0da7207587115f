"""Experiments (``conf/experiment/*.yaml``), real sweeps through the joblib launcher, and the sweep reports.

Every experiment composes and every job of its sweep plans; two tiny real multiruns go through Hydra's joblib
launcher in a subprocess (one plain, one through ``+experiment=transfer`` with its callbacks); the report is
checked on them and on hand-written results (laps not finished, stages off, the paper's numbers).
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import hydra
import pytest
from hydra.utils import instantiate

import ta_torch.app
import ta_torch.memory
from ta_torch.app import plan
from ta_torch.callbacks import LibraryWarmup, SweepReport, swept_keys
from ta_torch.partition import Airports, Partition
from ta_torch.report import load_jobs, main, write_report
from ta_torch.track import STANDARD_TRACKS

EXPERIMENTS = sorted(p.stem for p in (Path(ta_torch.app.CONF_DIR) / "experiment").glob("*.yaml"))
TINY = ["partition=single", "grid.dx=0.25", "grid.dy=0.25", "threads=1", "tensorboard=false", "figures=false"]


@pytest.fixture(scope="module")
def compose():
    with hydra.initialize_config_dir(config_dir=ta_torch.app.CONF_DIR, version_base="1.3"):
        yield lambda overrides, hydra_config=True: hydra.compose("config", overrides=overrides,
                                                                 return_hydra_config=hydra_config)


@pytest.fixture(autouse=True)
def machine_with_24_gib(monkeypatch):
    monkeypatch.setattr(ta_torch.memory, "available_bytes", lambda: 24 * 2**30)


def _ta_torch() -> list[str]:
    script = Path(sys.executable).parent / "ta-torch"
    return [str(script)] if script.exists() else [sys.executable, "-m", "ta_torch.app"]


def _sweep(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    proc = subprocess.run([*_ta_torch(), *args], check=False, cwd=cwd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


def _csv(path: Path) -> list[dict]:
    with path.open() as f:
        return list(csv.DictReader(f))


# ---- the experiment configs ----

def test_every_experiment_file_holds_only_global_overrides():
    assert set(EXPERIMENTS) == {"paper_tables", "coarseness", "transfer"}
    for name in EXPERIMENTS:
        text = (Path(ta_torch.app.CONF_DIR) / "experiment" / f"{name}.yaml").read_text()
        assert text.startswith("# @package _global_\n"), name


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_experiment_composes_and_every_job_plans(compose, name):
    cfg = compose([f"+experiment={name}"])
    assert cfg.hydra.mode.name == "MULTIRUN"
    assert cfg.hydra.launcher._target_.endswith("JoblibLauncher") and cfg.hydra.launcher.n_jobs == 2
    callbacks = {key: instantiate(node) for key, node in cfg.hydra.callbacks.items()}
    assert isinstance(callbacks["report"], SweepReport)
    params = dict(cfg.hydra.sweeper.params)
    assert len(params) == 1
    (key, values), = params.items()
    for value in values.split(","):  # each job of the sweep composes and passes plan()
        job = compose([f"+experiment={name}", f"{key}={value}"], hydra_config=False)
        p = plan(job)
        assert p.library_path is not None


def test_paper_tables_sweeps_m1_to_m4_with_the_papers_setup(compose):
    cfg = compose(["+experiment=paper_tables"])
    assert cfg.hydra.sweeper.params.track == "m1,m2,m3,m4"
    assert (cfg.partition.n_u, cfg.partition.n_h, cfg.partition.n_v) == (5, 5, 4)
    assert cfg.low_level._target_.endswith("ValueIteration") and cfg.abstract._target_.endswith("AbstractDP")
    assert cfg.stages.flat and cfg.stages.hrl and cfg.hydra.callbacks.report.kind == "tables"
    assert swept_keys(cfg) == {"track"}


def test_coarseness_partitions_and_overrides(compose):
    cfg = compose(["+experiment=coarseness"])
    assert cfg.track.name == "m4"
    assert cfg.hydra.sweeper.params.partition == "single,c3,paper,c7,airports,airports_c7"
    cells = []
    for choice in ("single", "c3", "paper", "c7", "airports", "airports_c7"):
        part = compose(["+experiment=coarseness", f"partition={choice}"], hydra_config=False).partition
        cells.append((part.n_u, part.n_h, part.n_v))
        if choice.startswith("airports"):
            made = instantiate(part)
            assert isinstance(made, Airports) and made.coarse() == Partition(3, 3, 2) and made.band == 0.5
    assert cells == [(1, 1, 1), (3, 3, 2), (5, 5, 4), (7, 7, 4), (5, 5, 4), (7, 7, 4)]
    assert compose(["+experiment=coarseness", "track=m2"]).track.name == "m2"  # the command line wins
    custom = compose(["+experiment=coarseness", "partition=single", "partition.n_u=2", "partition.n_v=3"])
    assert (custom.partition.n_u, custom.partition.n_h, custom.partition.n_v) == (2, 1, 3)


def test_transfer_sweeps_standard_and_own_tracks_over_one_library(compose):
    cfg = compose(["+experiment=transfer"])
    tiles = cfg.hydra.sweeper.params["track.tiles"].split(",")
    assert set(STANDARD_TRACKS.values()) <= set(tiles) and len(tiles) > 4
    libraries = {plan(compose(["+experiment=transfer", f"track.tiles={t}"], hydra_config=False)).library_path
                 for t in tiles}
    assert len(libraries) == 1  # every track reuses one option library


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_experiment_composes_for_slurm(compose, name):
    drop = ["~hydra.callbacks.library"] if "library" in compose([f"+experiment={name}"]).hydra.callbacks else []
    cfg = compose([f"+experiment={name}", "hydra/launcher=submitit_slurm", *drop])
    assert cfg.hydra.launcher._target_.endswith("SlurmLauncher")
    assert "library" not in cfg.hydra.callbacks and "report" in cfg.hydra.callbacks


def test_library_warmup_is_skipped_when_the_sweep_varies_the_library(compose, tmp_path, caplog):
    cfg = compose(["+experiment=coarseness", f"library.dir={tmp_path}"])
    assert swept_keys(cfg) == {"partition"}
    caplog.set_level("INFO", logger="ta_torch.callbacks")
    LibraryWarmup().on_multirun_start(cfg)
    assert "library warm-up skipped: the sweep varies partition" in caplog.text
    assert not list(tmp_path.iterdir())


# ---- real sweeps through the joblib launcher ----

def test_two_job_joblib_sweep_and_its_report(tmp_path):
    sweep = tmp_path / "sweep"
    _sweep(["-m", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2", "track.tiles=SS,SSS", *TINY,
            f"library.dir={tmp_path / 'lib'}", f"hydra.sweep.dir={sweep}"], cwd=tmp_path)
    jobs = load_jobs(sweep)
    assert sorted(j.tiles for j in jobs) == ["SS", "SSS"]
    for job in jobs:
        assert job.results["flat"]["finished"] and job.results["hrl"]["finished"]
    assert len(list((tmp_path / "lib").glob("*.safetensors"))) == 1  # both jobs share one library file

    main([str(sweep)])  # auto: these are not the standard tracks -> transfer
    md = (sweep / "report_transfer.md").read_text()
    assert "| SS | 2 |" in md and "| SSS | 3 |" in md
    rows = _csv(sweep / "transfer.csv")
    assert [r["track"] for r in rows] == ["SS", "SSS"]

    main([str(sweep), "--kind", "tables"])
    t1, t2 = _csv(sweep / "table1_baseline.csv"), _csv(sweep / "table2_hrl.csv")
    assert {r["track"]: r["steps"] for r in t1} == {j.track: str(j.results["flat"]["steps"]) for j in jobs}
    assert {r["track"] for r in t2} == {"SS", "SSS"} and all(r["paper steps"] == "" for r in t2)
    md = (sweep / "report_tables.md").read_text()
    assert "Table 1" in md and "Table 2" in md


def test_transfer_experiment_sweep_learns_one_library_and_reports_itself(tmp_path):
    sweep = tmp_path / "sweep"
    proc = _sweep(["+experiment=transfer", "track.tiles=SS,SSLS", "stages.flat=false", *TINY,
                   f"library.dir={tmp_path / 'lib'}", f"hydra.sweep.dir={sweep}"], cwd=tmp_path)
    assert "library warm-up: learned" in proc.stdout + proc.stderr
    jobs = load_jobs(sweep)
    assert len(jobs) == 2 and all(j.results["hrl"]["library"]["loaded"] for j in jobs)  # learned once, before
    assert all("flat" not in j.results for j in jobs)
    assert all("/" not in j.path.name for j in jobs) and all(j.path.parent == sweep for j in jobs)
    md = (sweep / "report_transfer.md").read_text()  # written by the SweepReport callback
    assert "Every job used one option library" in md and "| off |" in md
    assert [r["library loaded"] for r in _csv(sweep / "transfer.csv")] == ["True", "True"]


# ---- the report on hand-written results ----

def _job(folder: Path, name: str, tiles: str, flat=None, hrl=None, partition="5x5x4", sizes=None, **extra) -> None:
    results = {"track": tiles, **extra, "config": {}}
    if flat is not None:
        results["flat"] = {"steps": flat[0], "finished": flat[0] is not None, "cpu_s": flat[1], "wall_s": flat[1]}
    if hrl is not None:
        results["hrl"] = {"steps": hrl[0], "finished": hrl[0] is not None, "cpu_s": hrl[1], "wall_s": hrl[1],
                          "partition": partition,
                          "library": {"path": "lib.safetensors", "loaded": True, "cpu_s": hrl[2]}}
        if len(hrl) > 3:
            results["hrl"]["option_model"] = {"built": [], "loaded": ["SS"], "cpu_s": hrl[3]}
        if sizes is not None:  # (library bytes, option model bytes)
            results["hrl"]["library"]["bytes"] = sizes[0]
            results["hrl"].setdefault("option_model", {"built": [], "loaded": ["SS"], "cpu_s": 1.0})["bytes"] = sizes[1]
    (folder / name).mkdir(parents=True)
    (folder / name / "results.json").write_text(json.dumps(results))


def test_tables_report_prints_the_papers_numbers_and_never_a_number_for_a_lap_not_finished(tmp_path):
    _job(tmp_path, "0_track=m1", STANDARD_TRACKS["m1"], flat=(20, 10.0), hrl=(25, 1.0, 50.0, 7.0), regret=0.2,
         speedup=10.0)
    _job(tmp_path, "1_track=m2", STANDARD_TRACKS["m2"], flat=(None, 30.0), hrl=(None, 2.0, 50.0), regret=None,
         speedup=15.0)
    _job(tmp_path, "2_track=m3", STANDARD_TRACKS["m3"], hrl=(130, 3.0, 50.0))  # flat stage off
    (tmp_path / "3_track=m4" / ".hydra").mkdir(parents=True)  # a job that failed
    md = write_report(tmp_path, "tables").read_text()
    assert "| m1 | 20 | 10.0 | 10.0 | 20 | 600 |" in md
    assert "| m2 | not finished | 30.0 | 30.0 | 75 | 3350 |" in md
    assert "| m1 | 25 | 1.0 | 50.0 | 7.0 | True | 20% | 10.0x | 23 | 60.0 | 13% | 10.0x |" in md
    assert "| m2 | not finished |" in md and "| m3 | 130 |" in md
    assert "| m4 |" not in md and "1 jobs have no results.json" in md and "3_track=m4" in md
    t1 = _csv(tmp_path / "table1_baseline.csv")
    assert [r["track"] for r in t1] == ["m1", "m2"] and t1[1]["steps"] == "not finished"
    t2 = {r["track"]: r for r in _csv(tmp_path / "table2_hrl.csv")}
    assert t2["m2"]["steps"] == "not finished" and t2["m2"]["regret"] == ""
    assert t2["m3"]["regret"] == "" and t2["m3"]["paper steps"] == "122"  # no flat baseline for m3 anywhere


def test_a_baseline_from_another_sweep_gives_regret_to_jobs_without_flat(tmp_path):
    tiles = STANDARD_TRACKS["m3"]
    _job(tmp_path / "hrl_only", "0_track=m3", tiles, hrl=(125, 2.0, 50.0))
    _job(tmp_path / "tables", "0_track=m3", tiles, flat=(100, 500.0))
    main([str(tmp_path / "hrl_only"), "--kind", "transfer", "--baseline", str(tmp_path / "tables")])
    row, = _csv(tmp_path / "hrl_only" / "transfer.csv")
    assert row["regret"] == "0.2" and row["speed-up"] == "250.0" and row["flat steps"] == "100"
    assert "use a flat baseline from another job or --baseline" in (tmp_path / "hrl_only" / "report_transfer.md"
                                                                    ).read_text()


def test_coarseness_report_sorts_by_goal_sets_and_plots(tmp_path):
    tiles = STANDARD_TRACKS["m4"]
    parts = [("7x7x4", 262), ("1x1x1", None), ("3x3x2", 280), ("5x5x4-airports-3x3x2-0.5m", 270)]
    for k, (part, steps) in enumerate(parts):
        _job(tmp_path, f"{k}_partition={part}", tiles, flat=(211, 900.0), hrl=(steps, 1.0 + k, 10.0 * (k + 1)),
             partition=part, regret=None if steps is None else (steps - 211) / steps,
             sizes=(int(1e6 * (k + 1)), int(2.5e5 * (k + 1))))
    main([str(tmp_path)])  # auto: the partitions differ -> coarseness
    rows = _csv(tmp_path / "coarseness.csv")
    assert [(r["partition"], r["goal sets"], r["hierarchy"], r["HRL steps"]) for r in rows] == [
        ("1x1x1", "1", "flat", "not finished"), ("3x3x2", "18", "flat", "280"), ("7x7x4", "196", "flat", "262"),
        ("5x5x4-airports-3x3x2-0.5m", "100", "airports", "270")]  # flat grids first, then the airports rows
    assert [(r["library MB"], r["option model MB"]) for r in rows][-1] == ("4.0", "1.0")
    assert "| 5x5x4-airports-3x3x2-0.5m | 100 | airports | 270 | 40.0 | 4.0 |" in (
        tmp_path / "report_coarseness.md").read_text()
    assert (tmp_path / "coarseness.png").stat().st_size > 5_000
    assert "![coarseness](coarseness.png)" in (tmp_path / "report_coarseness.md").read_text()


def test_report_errors_teach(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main([str(tmp_path)])
    assert "no results.json under" in capsys.readouterr().err
    _job(tmp_path, "0_x", "SS", hrl=(5, 0.1, 1.0))
    with pytest.raises(ValueError, match="report kind 'plots' is unknown; choose one of auto, tables"):
        write_report(tmp_path, "plots")
