"""Experiments (``conf/experiment/*.yaml``), the warm-up, real sweeps through the joblib launcher, and the reports.

Every experiment composes and every job of its sweep plans; the warm-up learns what two or more jobs share, decided
from the jobs' own library files (a seed sweep of value iteration shares one, of Q-learning one per seed); tiny real
multiruns go through Hydra's joblib launcher in a subprocess (a plain one, and ``seeds``, ``paper_method`` and
``transfer_random`` with their callbacks; marked slow); the report is checked on them and on hand-written results (seeds, laps
not finished, borrowed baselines, the learners side by side, the paper's numbers, the benchmark's summary).
"""

from __future__ import annotations

import copy
import csv
import json
import pickle
import subprocess
import sys
from pathlib import Path

import hydra
import pytest
from hydra.utils import instantiate

import ta_torch.app
import ta_torch.config
import ta_torch.memory
import ta_torch.random_tracks
from ta_torch.app import plan
from ta_torch.callbacks import LibraryWarmup, SweepReport, job_configs, sweep_jobs, swept_keys
from ta_torch.experiment import library_need
from ta_torch.partition import Airports, Partition
from ta_torch.random_tracks import closes
from ta_torch.report import load_jobs, main, percentile, write_report
from ta_torch.track import STANDARD_TRACKS

EXPERIMENTS = sorted(p.stem for p in (Path(ta_torch.app.CONF_DIR) / "experiment").glob("*.yaml"))
TINY = ["partition=single", "grid.dx=0.25", "grid.dy=0.25", "threads=1", "tensorboard=false", "figures=false"]
COARSE = [*TINY, "grid.dx=0.5", "grid.dy=0.5"]  # the coarsest grid: plumbing, not lap quality
TINY_QLEARNING = ["low_level.n_cars=128", "low_level.steps_per_tile=10", "low_level.n_steps=20",
                  "abstract.n_cars=64", "abstract.explore_cars=64", "abstract.explore_steps=200"]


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
    assert set(EXPERIMENTS) == {"paper_tables", "seeds", "paper_method", "coarseness", "transfer", "transfer_random",
                                "tune_random", "peers", "scaling"}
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
    jobs = job_configs(cfg)
    assert len(jobs) == len(sweep_jobs(cfg)) > 1
    if name == "scaling":  # its 24-tile tracks of one seed: drawing all 30 tracks takes minutes
        jobs = [j for j in jobs if j.track.n_tiles == 24 and j.track.seed == 1]
    for job in jobs:  # each job of the sweep composes and passes plan()
        p = plan(job)
        assert (p.library_path is not None) == bool(job.stages.hrl)


def test_methods_run_the_flat_baseline_apart_from_each_abstract_learner(compose):
    stages, learners = {}, {}
    for method in ("flat", "dp", "dp_simulated", "qlearning"):
        cfg = compose(["+experiment=paper_tables", f"method={method}"], hydra_config=False)
        stages[method] = (cfg.stages.flat, cfg.stages.hrl)
        learners[method] = (cfg.abstract._target_.rsplit(".", 1)[-1], cfg.abstract.get("precompute"))
    assert stages == {"flat": (True, False), "dp": (False, True), "dp_simulated": (False, True),
                      "qlearning": (False, True)}
    assert learners["dp"] == ("AbstractDP", True) and learners["dp_simulated"] == ("AbstractDP", False)
    assert learners["qlearning"][0] == "AbstractQLearning"
    assert compose(["+experiment=paper_tables", "method=dp", "abstract=qlearning"],  # the command line wins
                   hydra_config=False).abstract._target_.endswith("AbstractQLearning")


def test_paper_tables_and_seeds_sweep_m1_to_m4_with_every_abstract_learner(compose):
    cfg = compose(["+experiment=paper_tables"])
    params = dict(cfg.hydra.sweeper.params)
    assert params == {"track": "m1,m2,m3,m4", "method": "flat,dp,dp_simulated,qlearning"}
    assert (cfg.partition.n_u, cfg.partition.n_h, cfg.partition.n_v) == (5, 5, 4)
    assert cfg.low_level._target_.endswith("ValueIteration") and cfg.hydra.callbacks.report.kind == "tables"
    assert swept_keys(cfg) == {"track", "method"}
    seeds = compose(["+experiment=seeds"])
    assert dict(seeds.hydra.sweeper.params) == {**params, "seed": "0,1,2,3,4"}
    assert seeds.hydra.callbacks.report.kind == "tables" and "seeds" in seeds.hydra.sweep.dir
    jobs = job_configs(seeds)
    assert len(jobs) == 80 and sorted({j.seed for j in jobs}) == [0, 1, 2, 3, 4]
    needs = {library_need(j) for j in jobs} - {None}  # value iteration has no seed: one library for all 5 seeds
    assert len({n.library_path for n in needs}) == 1
    assert len({n.model_settings for n in needs if n.model_settings is not None}) == 1


def test_paper_method_is_qlearning_everywhere_and_its_library_depends_on_the_seed(compose):
    cfg = compose(["+experiment=paper_method"])
    assert dict(cfg.hydra.sweeper.params) == {"track": "m1,m2,m3,m4", "method": "flat,qlearning"}
    assert cfg.hydra.callbacks.report.kind == "paper_method" and "library" in cfg.hydra.callbacks
    jobs = job_configs(cfg)
    assert all(j.low_level._target_.endswith("QLearning") and j.abstract._target_.endswith("AbstractQLearning")
               for j in jobs)
    assert len({library_need(j).library_path for j in jobs if j.stages.hrl}) == 1  # reused by the 4 tracks
    seeded = {library_need(compose(["+experiment=paper_method", "method=qlearning", f"seed={s}"], False))
              for s in (0, 1)}
    assert len(seeded) == 2  # Q-learning's library is learned per seed
    tiny = compose(["+experiment=paper_method", "method=flat", *TINY_QLEARNING], hydra_config=False)
    assert tiny.abstract.explore_steps == 200  # the flat job composes Algorithm 1 too, so its overrides apply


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
    assert cfg.hydra.sweeper.params.method == "flat,dp,dp_simulated,qlearning"
    libraries = {plan(compose(["+experiment=transfer", f"track.tiles={t}", "method=dp"], hydra_config=False)
                      ).library_path for t in tiles}
    assert len(libraries) == 1  # every track reuses one option library


def _random_tracks(compose, name: str) -> dict[tuple[int, int], str]:
    jobs = job_configs(compose([f"+experiment={name}", "method=flat"]))
    return {(j.track.n_tiles, j.track.seed): j.track.tiles for j in jobs}


def test_transfer_random_draws_20_fixed_tracks_disjoint_from_the_tuning_set(compose):
    bench, tune = _random_tracks(compose, "transfer_random"), _random_tracks(compose, "tune_random")
    assert len(bench) == 20 and len(set(bench.values())) == 20 and len(tune) == 10
    assert {n for n, _ in bench} == {10, 24, 40, 50, 60} and sum(n >= 40 for n, _ in bench) == 12
    assert not {s for _, s in bench} & {s for _, s in tune}  # tuning never sees a benchmark seed
    assert not {n for n, _ in bench} & {n for n, _ in tune}  # nor a benchmark length: no track can be in both
    assert sum(n >= 40 for n, _ in tune) == 6
    assert {closes(t) for t in bench.values()} == {True, False}  # laps and courses
    assert _random_tracks(compose, "transfer_random") == bench  # reproducible
    cfg = compose(["+experiment=transfer_random"])
    assert cfg.hydra.callbacks.report.kind == "transfer_random"
    needs = {library_need(j) for j in job_configs(cfg)} - {None}
    assert len({n.library_path for n in needs}) == 1  # the default library, shared


def test_scaling_sweeps_sizes_seeds_kinds_and_flat_against_dp(compose):
    cfg = compose(["+experiment=scaling"])
    assert cfg.hydra.callbacks.report.kind == "scaling" and "scaling" in cfg.hydra.sweep.dir
    jobs = sweep_jobs(cfg)
    assert len(jobs) == 60
    assert jobs[0][:2] == ["track.seed=1", "track.n_tiles=24"] and jobs[20][0] == "track.seed=2"  # seed by seed
    keys = {tuple(o.split("=", 1)[1].lower() for o in job[:4]) for job in jobs}
    assert keys == {(s, n, c, m) for s in "123" for n in ("24", "50", "100", "200", "400") for c in ("true", "false")
                    for m in ("flat", "dp")}
    job = compose(["+experiment=scaling", "track.n_tiles=24", "track.seed=1", "track.closed=true", "method=dp"],
                  hydra_config=False)
    assert job.low_level._target_.endswith("ValueIteration") and job.abstract.precompute and not job.stages.flat
    assert job.abstract.failure_cost > 400 * 4  # above any completion of a 400-tile lap (about 3 steps a tile)
    assert plan(job).track.closed and plan(job).track.n_tiles == 24


def test_random_track_config_resolves_its_tiles(compose):
    cfg = compose(["track=random", "track.n_tiles=12", "track.seed=3"], hydra_config=False)
    p = plan(cfg)
    assert p.track.name == "random_12_3" and p.track.n_tiles == 12
    assert cfg.track.tiles == ta_torch.random_tracks.random_tiles(12, 3)
    # the launchers pickle the resolvers with the config: they must pickle by name
    cloudpickle = pytest.importorskip("cloudpickle")  # what joblib's loky workers pickle with
    for dumps in (pickle.dumps, cloudpickle.dumps):
        assert pickle.loads(dumps(ta_torch.config.cached_random_tiles)) is ta_torch.config.cached_random_tiles


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_experiment_composes_for_slurm(compose, name):
    drop = ["~hydra.callbacks.library"] if "library" in compose([f"+experiment={name}"]).hydra.callbacks else []
    cfg = compose([f"+experiment={name}", "hydra/launcher=submitit_slurm", *drop])
    assert cfg.hydra.launcher._target_.endswith("SlurmLauncher")
    assert "library" not in cfg.hydra.callbacks and "report" in cfg.hydra.callbacks


# ---- the warm-up: what two or more jobs share is learned once, before them ----

def test_library_warmup_is_skipped_when_each_job_needs_its_own_library(compose, tmp_path, caplog):
    cfg = compose(["+experiment=coarseness", f"library.dir={tmp_path}"])
    assert swept_keys(cfg) == {"partition"}
    caplog.set_level("INFO", logger="ta_torch.callbacks")
    LibraryWarmup().on_multirun_start(cfg)
    assert "library warm-up skipped: each of the 6 libraries is read by one job only" in caplog.text
    assert not list(tmp_path.iterdir())


def test_library_warmup_learns_one_library_for_every_seed_of_value_iteration(compose, tmp_path, caplog):
    cfg = compose(["+experiment=seeds", "hydra.sweeper.params.track=m1", "hydra.sweeper.params.seed='0,1'",
                   "hydra.sweeper.params.method='flat,dp,dp_simulated'", *COARSE, f"library.dir={tmp_path}"])
    caplog.set_level("INFO", logger="ta_torch.callbacks")
    LibraryWarmup().on_multirun_start(cfg)  # seed is swept, and the warm-up still runs
    assert "4 with an HRL stage reading 1 libraries (1 shared)" in caplog.text
    assert "learned" in caplog.text and "; 4 jobs load it" in caplog.text
    assert "option model warm-up: built" in caplog.text and "2 jobs read it" in caplog.text
    assert len(list(tmp_path.glob("*.safetensors"))) == 1


def test_library_warmup_learns_one_qlearning_library_per_seed(compose, tmp_path, caplog):
    cfg = compose(["+experiment=paper_method", "hydra.sweeper.params.track='m1,m2'",
                   "+hydra.sweeper.params.seed='0,1'", *TINY, *TINY_QLEARNING, f"library.dir={tmp_path}"])
    caplog.set_level("INFO", logger="ta_torch.callbacks")
    LibraryWarmup().on_multirun_start(cfg)
    assert "4 with an HRL stage reading 2 libraries (2 shared)" in caplog.text
    assert caplog.text.count("; 2 jobs load it") == 2 and len(list(tmp_path.glob("*.safetensors"))) == 2


# ---- real sweeps through the joblib launcher ----

@pytest.mark.slow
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
    assert "| SS | 2 | DP, stored option model | 1 | 1/1 |" in md and "| SSS | 3 |" in md
    rows = _csv(sweep / "transfer.csv")
    assert [r["track"] for r in rows] == ["SS", "SSS"]

    main([str(sweep), "--kind", "tables"])
    t1, t2 = _csv(sweep / "table1_baseline.csv"), _csv(sweep / "table2_hrl.csv")
    assert {r["track"]: r["steps"] for r in t1} == {j.track: str(float(j.results["flat"]["steps"])) for j in jobs}
    assert {r["track"] for r in t2} == {"SS", "SSS"} and all(r["paper steps"] == "" for r in t2)
    md = (sweep / "report_tables.md").read_text()
    assert "Table 1" in md and "Table 2" in md


@pytest.mark.slow
def test_two_job_sweep_through_submitit_runs_reports_and_resumes(tmp_path):
    """The cluster path: submitit's local executor runs each job in its own process as on SLURM (pickled task,
    results read back by the submitting host). The warm-up learns the shared library first; run again, no job runs."""
    sweep = tmp_path / "sweep"
    args = ["-m", "hydra/launcher=submitit_local", "track.tiles=SS,SSS", *COARSE,
            "+hydra.callbacks.library._target_=ta_torch.callbacks.LibraryWarmup",
            f"library.dir={tmp_path / 'lib'}", f"hydra.sweep.dir={sweep}"]
    proc = _sweep(args, cwd=tmp_path)
    assert "library warm-up: learned" in proc.stdout + proc.stderr
    jobs = load_jobs(sweep)
    assert sorted(j.tiles for j in jobs) == ["SS", "SSS"]
    for job in jobs:
        assert job.results["flat"]["finished"] and job.results["hrl"]["finished"]
        assert job.results["hrl"]["library"]["loaded"]  # learned once, by the warm-up
        assert (job.path / "trajectories" / "hrl.json").exists()
    assert list(sweep.glob(".submitit/*/*_result.pkl"))  # the jobs went through submitit
    md = (sweep / "report_transfer.md").read_text()
    assert "2 jobs with results" in md and "| SS | 2 |" in md and "| SSS | 3 |" in md
    written = {j.path.name: (j.path / "results.json").stat().st_mtime_ns for j in jobs}
    _sweep(args, cwd=tmp_path)
    assert {j.path.name: (j.path / "results.json").stat().st_mtime_ns for j in load_jobs(sweep)} == written
    logs = [(sweep / name / "app.log").read_text() for name in written]
    assert all("not run again" in log for log in logs)


@pytest.mark.slow
def test_seeds_experiment_sweep_shares_one_library_and_reports_spread(tmp_path):
    sweep = tmp_path / "sweep"
    proc = _sweep(["+experiment=seeds", "track=m1", "seed=0,1", "method=flat,dp,dp_simulated", *COARSE,
                   f"library.dir={tmp_path / 'lib'}", f"hydra.sweep.dir={sweep}"], cwd=tmp_path)
    assert "library warm-up: learned" in proc.stdout + proc.stderr
    jobs = load_jobs(sweep)
    assert len(jobs) == 6 and sorted({j.seed for j in jobs}) == [0, 1]
    assert all(j.results["hrl"]["library"]["loaded"] for j in jobs if "hrl" in j.results)
    assert len(list((tmp_path / "lib").glob("*.safetensors"))) == 1
    md = (sweep / "report_tables.md").read_text()
    assert "seeds 0,1" in md and "| m1 | value iteration | 2 (seeds 0,1) | 2/2 |" in md
    assert "| m1 | DP, stored option model | 2 (seeds 0,1) | 2/2 |" in md
    assert "| m1 | DP, options simulated per run | 2 (seeds 0,1) | 2/2 |" in md
    assert "Not run in this sweep: Algorithm 1 (method=qlearning)" in md and "| not run | not run |" in md
    learners, = _csv(sweep / "learners.csv")
    dp, sim = (float(learners[f"speed-up ({m})"]) for m in ("DP, stored option model",
                                                             "DP, options simulated per run"))
    assert dp > 0 and sim > 0 and learners["speed-up (Algorithm 1)"] == ""
    for job in _csv(sweep / "jobs.csv"):  # each HRL job borrowed the flat job of its own seed
        if job["method"] != "flat":
            assert f"seed={job['seed']}," in job["flat from"] and "method=flat" in job["flat from"]
    assert (sweep / "learners.png").stat().st_size > 5_000


@pytest.mark.slow
def test_paper_method_sweep_compares_with_the_paper(tmp_path):
    sweep = tmp_path / "sweep"
    _sweep(["+experiment=paper_method", "track=m1", *TINY, *TINY_QLEARNING, f"library.dir={tmp_path / 'lib'}",
            f"hydra.sweep.dir={sweep}"], cwd=tmp_path)
    jobs = load_jobs(sweep)
    assert {j.method for j in jobs} == {"flat", "qlearning"} and {j.flat_learner for j in jobs} == {"Q-learning"}
    md = (sweep / "report_paper_method.md").read_text()
    assert "The paper's method against the paper" in md and "| m1 | Q-learning | 1 |" in md
    row, = _csv(sweep / "paper_method.csv")
    assert row["paper regret"] == "0.13" and row["paper speed-up"] == "10.0"
    hrl, flat = (next(j for j in jobs if j.method == m).results for m in ("qlearning", "flat"))
    assert float(row["speed-up"]) == pytest.approx(flat["flat"]["cpu_s"] / hrl["hrl"]["cpu_s"], rel=5e-3)  # the report gives 3 significant digits
    assert row["regret at most the paper's"].startswith(("yes", "no"))


@pytest.mark.slow
def test_transfer_random_sweep_learns_one_library_and_summarises(tmp_path):
    sweep = tmp_path / "sweep"
    proc = _sweep(["+experiment=transfer_random", "track.n_tiles=4,6", "track.seed=1", "track.closed=true",
                   "method=flat,dp", *COARSE, f"library.dir={tmp_path / 'lib'}", f"hydra.sweep.dir={sweep}"],
                  cwd=tmp_path)
    assert "library warm-up: learned" in proc.stdout + proc.stderr
    jobs = load_jobs(sweep)
    assert len(jobs) == 4 and {j.track for j in jobs} == {"random_4_1", "random_6_1"}
    assert all(j.results["hrl"]["library"]["loaded"] for j in jobs if j.method == "dp")  # learned once, before
    assert all("/" not in j.path.name for j in jobs) and all(j.path.parent == sweep for j in jobs)
    md = (sweep / "report_transfer_random.md").read_text()
    assert "| random_4_1 | 4 | lap | DP, stored option model |" in md
    summary = {r["subset"]: r for r in _csv(sweep / "transfer_random_summary.csv")}
    assert set(summary) == {"all"} and summary["all"]["tracks"] == "2"  # no track of 40 tiles here
    regrets = [float(r["regret"]) for r in _csv(sweep / "transfer_random.csv") if r["regret"]]
    if regrets:
        assert float(summary["all"]["regret max"]) == pytest.approx(max(regrets), abs=1e-4)
    assert (sweep / "transfer_random.png").stat().st_size > 5_000


# ---- the report on hand-written results ----

def _job(folder: Path, name: str, tiles: str, flat=None, hrl=None, partition="5x5x4", seed=None, method="dp",
         learner="ValueIteration", config=None, sizes=None, drive=None, **extra) -> None:
    """A results.json: ``flat``/``hrl`` are (steps or None, CPU s[, library CPU s[, model CPU s]]); ``sizes``:
    (library bytes, option model bytes); ``drive``: the lap controller's CPU s (``hrl.drive_cpu_s``)."""
    cfg = {} if seed is None else {"seed": seed, "low_level": {"_target_": f"ta_torch.learners.settings.{learner}",
                                                               **({"seed": seed} if learner == "QLearning" else {})}}
    results = {"track": tiles, **extra, "config": {**cfg, **(config or {})}}
    if flat is not None:
        results["flat"] = {"steps": flat[0], "finished": flat[0] is not None, "cpu_s": flat[1], "wall_s": flat[1]}
    if hrl is not None:
        abstract = {"name": "qlearning"} if method == "qlearning" else {"name": "dp",
                                                                         "precompute": method == "dp"}
        results["hrl"] = {"steps": hrl[0], "finished": hrl[0] is not None, "cpu_s": hrl[1], "wall_s": hrl[1],
                          "partition": partition, "abstract": abstract,
                          "library": {"path": "lib.safetensors", "loaded": True, "cpu_s": hrl[2]}}
        if drive is not None:
            results["hrl"]["drive_cpu_s"] = drive
        if len(hrl) > 3:
            results["hrl"]["option_model"] = {"built": [], "loaded": ["SS"], "cpu_s": hrl[3]}
        if sizes is not None:  # (library bytes, option model bytes)
            results["hrl"]["library"]["bytes"] = sizes[0]
            results["hrl"].setdefault("option_model", {"built": [], "loaded": ["SS"], "cpu_s": 1.0})["bytes"] = sizes[1]
    (folder / name).mkdir(parents=True)
    (folder / name / "results.json").write_text(json.dumps(results))


def test_tables_report_prints_the_papers_numbers_and_never_a_number_for_a_lap_not_finished(tmp_path):
    _job(tmp_path, "0_track=m1", STANDARD_TRACKS["m1"], flat=(20, 10.0), hrl=(25, 1.0, 50.0, 7.0), regret=0.2,
         speedup=10.0, drive=1.5)
    _job(tmp_path, "1_track=m2", STANDARD_TRACKS["m2"], flat=(None, 30.0), hrl=(None, 2.0, 50.0), regret=None,
         speedup=15.0)
    _job(tmp_path, "2_track=m3", STANDARD_TRACKS["m3"], hrl=(130, 3.0, 50.0))  # flat stage off
    (tmp_path / "3_track=m4" / ".hydra").mkdir(parents=True)  # a job that failed
    md = write_report(tmp_path, "tables").read_text()
    assert "| m1 | ? | 1 | 1/1 | 20 | 10.0 | 10.0 | 20 | 600 |" in md
    assert "| m2 | ? | 1 | 0/1 | not finished | 30.0 | 30.0 | 75 | 3350 |" in md
    # speed-up end to end: not recorded, so from the stages: 10 / (1.0 + 1.5)
    assert ("| m1 | DP, stored option model | 1 | 1/1 | 25 | 1.0 | 50.0 | 7.0 | True | 1.5 | 20% | 10.0x | 4.0x | 23 "
            "| 60.0 | 13% | 10.0x |") in md
    assert "| m2 | DP, stored option model | 1 | 0/1 | not finished |" in md and "| 130 |" in md
    assert "| m4 |" not in md and "1 jobs have no results.json" in md and "3_track=m4" in md
    assert "No flat result for m3" in md
    t1 = _csv(tmp_path / "table1_baseline.csv")
    assert [r["track"] for r in t1] == ["m1", "m2"] and t1[1]["steps"] == "not finished"
    t2 = {r["track"]: r for r in _csv(tmp_path / "table2_hrl.csv")}
    assert t2["m2"]["steps"] == "not finished" and t2["m2"]["regret"] == ""
    assert t2["m3"]["regret"] == "" and t2["m3"]["paper steps"] == "122"  # no flat baseline for m3 anywhere
    assert {"steps sd", "steps min", "steps max", "regret sd"} <= set(t2["m1"])


def test_seeds_are_aggregated_per_track_and_learner_with_their_spread(tmp_path):
    m1 = STANDARD_TRACKS["m1"]
    for seed, (hrl_steps, sim_steps, q_steps) in enumerate([(25, 26, 30), (26, 26, None), (27, 29, 28)]):
        _job(tmp_path, f"{seed}_method=flat", m1, flat=(24, 6.0 + seed), seed=seed)
        _job(tmp_path, f"{seed}_method=dp", m1, hrl=(hrl_steps, 0.2, 100.0, 30.0), seed=seed, method="dp")
        _job(tmp_path, f"{seed}_method=dp_simulated", m1, hrl=(sim_steps, 2.0, 100.0), seed=seed,
             method="dp_simulated")
        _job(tmp_path, f"{seed}_method=qlearning", m1, hrl=(q_steps, 4.0, 100.0), seed=seed, method="qlearning")
    md = write_report(tmp_path, "tables").read_text()
    assert "| m1 | value iteration | 3 (seeds 0-2) | 3/3 | 24 | 7.0 ± 1.0 (6.0-8.0) |" in md
    # steps 25, 26, 27: mean 26, sd 1; regrets 1/25, 2/26, 3/27; speed-ups 30, 35, 40
    assert "| m1 | DP, stored option model | 3 (seeds 0-2) | 3/3 | 26.0 ± 1.0 (25-27) | 0.200 |" in md
    assert "| 7.6% ± 3.6 (4.0-11.1%) | 35.0x ± 5.0 (30.0-40.0x) |" in md
    assert "| m1 | Algorithm 1 | 3 (seeds 0-2) | 2/3 | 29.0 ± 1.4 (28-30) |" in md  # seed 1 did not finish
    t2 = {r["abstract learner"]: r for r in _csv(tmp_path / "table2_hrl.csv")}
    assert (t2["DP, stored option model"]["steps"], t2["DP, stored option model"]["steps sd"]) == ("26.0", "1.0")
    assert t2["Algorithm 1"]["finished"] == "2/3" and t2["Algorithm 1"]["steps min"] == "28"
    learners, = _csv(tmp_path / "learners.csv")
    assert float(learners["speed-up (DP, stored option model)"]) == 35.0
    assert float(learners["speed-up (DP, options simulated per run)"]) == 3.5
    assert float(learners["speed-up (Algorithm 1)"]) == 1.75
    assert float(learners["flat CPU s"]) == 7.0  # each seed's flat job counted once
    assert (tmp_path / "learners.png").stat().st_size > 5_000
    jobs = _csv(tmp_path / "jobs.csv")
    assert len(jobs) == 12 and {j["flat from"] for j in jobs if j["seed"] == "2" and j["method"] != "flat"} == {
        "2_method=flat"}


def test_baselines_match_track_seed_grid_and_flat_learner(tmp_path):
    m1 = STANDARD_TRACKS["m1"]
    grid = {"grid": {"dx": 0.05}}
    _job(tmp_path, "0_flat", m1, flat=(24, 10.0), seed=0, config=grid)
    _job(tmp_path, "1_hrl", m1, hrl=(25, 1.0, 9.0), seed=1, config=grid)  # value iteration: lent across seeds
    _job(tmp_path, "2_hrl", m1, hrl=(25, 1.0, 9.0), seed=0, config={"grid": {"dx": 0.25}})  # another grid
    _job(tmp_path, "3_qflat", m1, flat=(26, 20.0), seed=0, learner="QLearning", config=grid)
    _job(tmp_path, "4_qhrl", m1, hrl=(30, 2.0, 9.0), seed=1, learner="QLearning", config=grid)  # Q: never another seed
    _job(tmp_path, "5_qhrl", m1, hrl=(30, 2.0, 9.0), seed=0, learner="QLearning", config=grid)
    write_report(tmp_path, "transfer")
    by_job = {j["job"]: j for j in _csv(tmp_path / "jobs.csv")}
    assert by_job["1_hrl"]["flat from"] == "0_flat" and by_job["2_hrl"]["flat from"] == ""
    assert by_job["4_qhrl"]["flat from"] == "" and by_job["5_qhrl"]["flat from"] == "3_qflat"
    assert float(by_job["5_qhrl"]["speed-up"]) == 10.0


def test_the_speedup_end_to_end_counts_the_lap_controller_and_borrows_the_flat_stage(tmp_path):
    """flat CPU s / (abstract CPU s + lap controller CPU s), from the stages where a job did not record it."""
    m1 = STANDARD_TRACKS["m1"]
    _job(tmp_path, "0_flat", m1, flat=(24, 12.0), seed=0)
    _job(tmp_path, "1_dp", m1, hrl=(25, 0.5, 9.0, 2.0), seed=0, drive=1.5)  # borrows 0_flat: 12 / (0.5 + 1.5)
    _job(tmp_path, "2_both", m1, flat=(24, 8.0), hrl=(26, 0.4, 9.0), seed=1, drive=3.6)  # its own: 8 / 4
    _job(tmp_path, "3_old", m1, hrl=(25, 0.5, 9.0), seed=0)  # no controller time recorded: no figure
    _job(tmp_path, "4_rec", m1, hrl=(25, 1.0, 9.0), seed=0, drive=1.0, speedup_end_to_end=7.0)  # recorded: as is
    write_report(tmp_path, "tables")
    by_job = {j["job"]: j for j in _csv(tmp_path / "jobs.csv")}
    assert by_job["1_dp"]["flat from"] == "0_flat" and by_job["1_dp"]["lap controller CPU s"] == "1.5"
    assert float(by_job["1_dp"]["speed-up end to end"]) == pytest.approx(12.0 / (0.5 + 1.5))
    assert float(by_job["1_dp"]["speed-up"]) == pytest.approx(12.0 / 0.5)  # the speed-up is left as it was
    assert float(by_job["2_both"]["speed-up end to end"]) == pytest.approx(8.0 / (0.4 + 3.6))
    assert by_job["3_old"]["speed-up end to end"] == "" and by_job["3_old"]["speed-up"] != ""
    assert float(by_job["4_rec"]["speed-up end to end"]) == 7.0
    t2, = _csv(tmp_path / "table2_hrl.csv")
    assert float(t2["speed-up end to end"]) == pytest.approx(5.0)  # mean of 6, 2, 7 (3_old has none)
    assert float(t2["speed-up end to end sd"]) == pytest.approx(7 ** 0.5, abs=1e-3)
    learners, = _csv(tmp_path / "learners.csv")
    assert float(learners["speed-up end to end (DP, stored option model)"]) == pytest.approx(5.0)
    assert learners["speed-up end to end (Algorithm 1)"] == ""  # not run
    md = (tmp_path / "report_tables.md").read_text()
    assert "| 5.0x ± 2.6 (2.0-7.0x) |" in md and "flat CPU s / (abstract-stage CPU s + lap CPU s)" in md
    for kind, name in (("transfer", "transfer.csv"), ("peers", "peers.csv")):
        write_report(tmp_path, kind)
        row = next(r for r in _csv(tmp_path / name) if r.get("abstract learner", r.get("method")) in (
            "DP, stored option model", "HRL"))
        assert float(row["speed-up end to end"]) == pytest.approx(5.0)
    transfer = next(r for r in _csv(tmp_path / "transfer.csv") if r["abstract learner"] != "off")
    assert float(transfer["option model CPU s"]) == 2.0  # 1_dp's: the only job with an option model


def test_the_report_names_each_dp_variant_and_a_controller_other_than_the_methods_own(tmp_path):
    """The DP on cells or on entry values, and the plain argmin or the look-ahead, are four rows, each labelled."""
    m1 = STANDARD_TRACKS["m1"]
    argmin = {"lookahead": 0, "centre_tie": 0.0, "cruise_tie": 0.0}
    look = {"lookahead": 2, "centre_tie": 0.25, "cruise_tie": 1.0}
    _job(tmp_path, "0_flat", m1, flat=(24, 12.0), seed=0)
    for i, (values, controller) in enumerate([("cell", look), ("cell", argmin), ("entry", argmin), ("entry", look)]):
        _job(tmp_path, f"{i + 1}_dp", m1, hrl=(25 + i, 0.5, 9.0), seed=0, drive=1.0)
        path = tmp_path / f"{i + 1}_dp" / "results.json"
        results = json.loads(path.read_text())
        results["hrl"]["abstract"]["values"] = values
        results["hrl"]["controller"] = controller
        path.write_text(json.dumps(results))
    assert [j.method for j in load_jobs(tmp_path)] == ["flat", "dp", "dp_argmin", "dp_entry", "dp_entry_lookahead"]
    write_report(tmp_path, "transfer")
    labels = [r["abstract learner"] for r in _csv(tmp_path / "transfer.csv") if r["abstract learner"] != "off"]
    assert labels == ["DP, stored option model", "DP, stored option model, plain argmin",
                      "DP, entry values, plain argmin", "DP, entry values, look-ahead"]


def test_a_baseline_from_another_sweep_gives_regret_to_jobs_without_flat(tmp_path):
    tiles = STANDARD_TRACKS["m3"]
    _job(tmp_path / "hrl_only", "0_track=m3", tiles, hrl=(125, 2.0, 50.0))
    _job(tmp_path / "tables", "0_track=m3", tiles, flat=(100, 500.0))
    main([str(tmp_path / "hrl_only"), "--kind", "transfer", "--baseline", str(tmp_path / "tables")])
    row, = _csv(tmp_path / "hrl_only" / "transfer.csv")
    assert row["regret"] == "0.2" and row["speed-up"] == "250.0" and row["flat steps"] == "100.0"
    assert "use the flat result of another job of the same track and seed (or --baseline)" in (
        tmp_path / "hrl_only" / "report_transfer.md").read_text()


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
        ("1x1x1", "1", "flat", "not finished"), ("3x3x2", "18", "flat", "280.0"), ("7x7x4", "196", "flat", "262.0"),
        ("5x5x4-airports-3x3x2-0.5m", "100", "airports", "270.0")]  # flat grids first, then the airports rows
    assert [(r["library MB"], r["option model MB"]) for r in rows][-1] == ("4.0", "1.0")
    assert "| 5x5x4-airports-3x3x2-0.5m | 100 | airports | DP, stored option model | 1 | 1/1 | 270 | 40.0 | 4.0 |" in (
        tmp_path / "report_coarseness.md").read_text()
    assert (tmp_path / "coarseness.png").stat().st_size > 5_000
    assert "![coarseness](coarseness.png)" in (tmp_path / "report_coarseness.md").read_text()


def test_transfer_random_summary_reads_mean_p90_and_max_over_tracks(tmp_path):
    tracks = {"A": (10, [0.02, 0.04]), "B": (40, [0.10, None]), "C": (50, [0.06, 0.08]), "D": (60, [None, None])}
    for name, (n, regrets) in tracks.items():
        tiles = "S" * n
        config = {"track": {"name": f"random_{n}_{name}", "n_tiles": n, "seed": 1}}
        for seed, r in enumerate(regrets):
            hrl_steps = None if r is None else round(100 / (1 - r))
            _job(tmp_path, f"{name}{seed}_flat", tiles, flat=(100, 60.0), seed=seed, config=config)
            _job(tmp_path, f"{name}{seed}_dp", tiles, hrl=(hrl_steps, 2.0 * (seed + 1), 9.0, 3.0), seed=seed,
                 config=config, drive=2.0)
    md = write_report(tmp_path).read_text()  # auto: every track is a random one
    assert "transfer_random report" in md and "| random_40_B | 40 | course | DP, stored option model |" in md
    summary = {r["subset"]: r for r in _csv(tmp_path / "transfer_random_summary.csv")}
    regrets = {}
    for name, (n, rs) in tracks.items():  # per track: the mean over the seeds whose laps finished
        steps = [round(100 / (1 - r)) for r in rs if r is not None]
        if steps:
            regrets[name] = sum((s - 100) / s for s in steps) / len(steps)
    values = sorted(regrets.values())
    assert float(summary["all"]["regret mean"]) == pytest.approx(sum(values) / len(values), abs=1e-4)
    assert float(summary["all"]["regret p90"]) == pytest.approx(percentile(values, 90), abs=1e-4)
    assert float(summary["all"]["regret max"]) == pytest.approx(max(values), abs=1e-4)
    assert summary["all"]["tracks finished"] == "2/4"  # B lost a seed, D never finished
    long = summary[">= 40 tiles"]
    assert long["tracks"] == "3" and float(long["speed-up mean"]) == pytest.approx(22.5)  # mean(60 / 2, 60 / 4)
    assert float(long["speed-up min"]) == pytest.approx(22.5)
    # the lap controller's 2 s with the abstract stage: mean(60 / 4, 60 / 6) on every track
    assert float(long["speed-up end to end mean"]) == pytest.approx(12.5)
    assert float(long["speed-up end to end min"]) == pytest.approx(12.5)
    assert percentile([1.0, 2.0, 3.0, 4.0], 90) == pytest.approx(3.7) and percentile([5.0], 90) == 5.0


def test_paper_method_verdicts_count_runs_that_meet_the_paper(tmp_path):
    m4 = STANDARD_TRACKS["m4"]
    for seed, steps in enumerate([160, 170, None]):  # regrets 6.9%, 12.4%, not finished
        _job(tmp_path, f"{seed}_flat", m4, flat=(149, 40.0), seed=seed, learner="QLearning")
        _job(tmp_path, f"{seed}_q", m4, hrl=(steps, 1.0 + seed, 9.0), seed=seed, learner="QLearning",
             method="qlearning")
    md = write_report(tmp_path, "paper_method").read_text()
    row, = _csv(tmp_path / "paper_method.csv")
    assert row["regret at most the paper's"] == "no (2/3 runs)"  # a lap not finished never meets it
    assert row["speed-up at least the paper's"] == "yes (2/3 runs)"  # speed-ups 40, 20, 13.3 against 19
    assert "| m4 | Q-learning | 3 (seeds 0-2) | 2/3 |" in md and "not the paper's Q-learning" not in md


def test_report_errors_teach(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main([str(tmp_path)])
    assert "no results.json under" in capsys.readouterr().err
    _job(tmp_path, "0_x", "SS", hrl=(5, 0.1, 1.0))
    with pytest.raises(ValueError, match="report kind 'plots' is unknown; choose one of auto, tables"):
        write_report(tmp_path, "plots")


def test_results_of_older_runs_still_report(tmp_path):
    """A job with both stages (the experiments before methods) lends its flat result and reports its own regret."""
    m1 = STANDARD_TRACKS["m1"]
    _job(tmp_path, "0_both", m1, flat=(24, 8.0), hrl=(25, 0.4, 100.0), seed=0, regret=1 / 25, speedup=20.0)
    old = json.loads((tmp_path / "0_both" / "results.json").read_text())
    del old["hrl"]["abstract"]  # recorded before abstract learners described themselves: read from the config
    old["config"]["abstract"] = {"_target_": "ta_torch.abstract.AbstractDP"}
    (tmp_path / "0_both" / "results.json").write_text(json.dumps(copy.deepcopy(old)))
    write_report(tmp_path, "tables")
    t2, = _csv(tmp_path / "table2_hrl.csv")
    assert t2["abstract learner"] == "DP, stored option model" and t2["speed-up"] == "20.0"
