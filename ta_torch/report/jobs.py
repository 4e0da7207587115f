"""A sweep's jobs: finding and loading their ``results.json`` (``load_jobs``), what each one ran (``Job``), the flat
baseline a job without one borrows (``Baselines``), one row of numbers per job (``Row``) and the report kind a sweep
gets by default (``detect_kind``)."""

from __future__ import annotations

import json
import logging
import math
import re
from dataclasses import dataclass
from pathlib import Path

from ta_torch.evaluate import regret, speedup, speedup_end_to_end
from ta_torch.policy import ControllerSettings
from ta_torch.random_tracks import closes
from ta_torch.track import STANDARD_TRACKS

log = logging.getLogger("ta_torch.report")

KINDS = ("tables", "coarseness", "transfer", "transfer_random", "paper_method", "peers", "scaling")
# The paper's Table 1 (baseline: steps, CPU s) and Table 2 (HRL: steps, CPU s, regret, speed-up).
PAPER_BASELINE = {"m1": (20, 600.0), "m2": (75, 3350.0), "m3": (100, 5910.0), "m4": (211, 24220.0)}
PAPER_HRL = {"m1": (23, 60.0, 0.13, 10.0), "m2": (94, 350.0, 0.20, 10.0), "m3": (122, 490.0, 0.18, 12.0),
             "m4": (261, 800.0, 0.19, 19.0)}
TRACK_NAMES = {tiles: name for name, tiles in STANDARD_TRACKS.items()}
NOT_FINISHED, OFF, NONE, NOT_RUN = "not finished", "off", "-", "not run"
# What a job ran (conf/method/*.yaml), and its label in every table.
METHODS = {"flat": "flat baseline", "dp": "DP, stored option model", "dp_simulated": "DP, options simulated per run",
           "qlearning": "Algorithm 1", "dqn": "DQN (SB3)", "ppo": "PPO (SB3)",
           "dp_argmin": "DP, stored option model, plain argmin", "dp_simulated_argmin":
           "DP, options simulated per run, plain argmin", "qlearning_argmin": "Algorithm 1, plain argmin",
           "dp_entry": "DP, entry values, plain argmin", "dp_entry_lookahead": "DP, entry values, look-ahead"}
HRL_METHODS = ("dp", "dp_simulated", "qlearning")
PEER_METHODS = ("dqn", "ppo")  # the peer stage's agents (conf/peer)
# low_level._target_ (or the flat stage's recorded learner name) -> label
LEARNERS = {"ValueIteration": "value iteration", "QLearning": "Q-learning", "value_iteration": "value iteration",
            "qlearning": "Q-learning"}
LONG_TRACK_TILES = 40  # the transfer benchmark reports the speed-up on tracks of at least this many tiles apart
SCALING_TILES = 200  # a sweep of random tracks that reaches this length is a scaling sweep (detect_kind)


@dataclass
class Job:
    """One job of a sweep: its directory and its ``results.json``."""

    path: Path
    results: dict

    @property
    def tiles(self) -> str:
        return self.results["track"]

    @property
    def config(self) -> dict:
        return self.results.get("config") or {}

    @property
    def track(self) -> str:
        """The standard name (m1-m4) when the tiles are a standard track's, a random track's name
        (``random_<n_tiles>_<seed>``), else the tile string."""
        if self.tiles in TRACK_NAMES:
            return TRACK_NAMES[self.tiles]
        track = self.config.get("track") or {}
        return track["name"] if "n_tiles" in track and track.get("name") else self.tiles

    @property
    def seed(self) -> int | None:
        return self.config.get("seed")

    @property
    def method(self) -> str:
        """Its abstract learner for a job with an HRL stage (``METHODS``; another learner's name as it recorded it),
        else the deep agent of its peer stage (``dqn``, ``ppo``), else ``flat`` (whichever its flat learner).

        The lap controller is named where it is not the learner's own (``conf/method``): ``_argmin`` for the plain
        argmin with the completion values, ``_lookahead`` for the look-ahead with values at entry nodes (``dp_entry``).
        """
        hrl = self.stage("hrl")
        if hrl is None:
            peer = self.stage("peer")
            if peer is not None and self.stage("flat") is None:
                return str(peer.get("agent", "peer"))
            return "flat"
        abstract = hrl.get("abstract") or self.config.get("abstract") or {}
        name = abstract.get("name") or str(abstract.get("_target_", "?")).rsplit(".", 1)[-1]
        argmin = is_argmin(hrl.get("controller") or self.config.get("controller") or {})
        if name in ("dp", "AbstractDP") and abstract.get("values", "cell") == "entry":
            return "dp_entry" if argmin else "dp_entry_lookahead"
        if name in ("dp", "AbstractDP"):
            name = "dp" if abstract.get("precompute", True) else "dp_simulated"
        elif name in ("qlearning", "AbstractQLearning"):
            name = "qlearning"
        return f"{name}_argmin" if argmin else name

    @property
    def flat_learner(self) -> str:
        """The low-level learner of the flat baseline (and of the option library): a label from the config, else from
        what the flat stage recorded (``flat.learner.name``), ``?`` if neither says."""
        target = str((self.config.get("low_level") or {}).get("_target_", "?")).rsplit(".", 1)[-1]
        if target == "?":
            target = str(((self.stage("flat") or {}).get("learner") or {}).get("name", "?"))
        return LEARNERS.get(target, target)

    def stage(self, name: str) -> dict | None:
        return self.results.get(name)


def is_argmin(controller: dict) -> bool:
    """Whether a run's ``controller`` settings (a missing key: its default) are the plain argmin,
    ``ControllerSettings.argmin()``: no look-ahead, no ties."""
    default, plain = ControllerSettings(), ControllerSettings.argmin()
    return all(controller.get(key, getattr(default, key)) == getattr(plain, key)
               for key in ("lookahead", "centre_tie", "cruise_tie"))


def method_label(method: str) -> str:
    return METHODS.get(method, method)


def _job_number(path: Path) -> tuple[float, str]:
    match = re.match(r"(\d+)_", path.name)
    return (int(match.group(1)) if match else math.inf, str(path))


def load_jobs(sweep_dir: Path | str) -> list[Job]:
    """Every job under ``sweep_dir`` with a readable ``results.json``, in job order."""
    jobs = []
    for path in Path(sweep_dir).rglob("results.json"):
        try:
            jobs.append(Job(path.parent, json.loads(path.read_text())))
        except (OSError, json.JSONDecodeError) as err:
            log.warning("skipping %s: %s", path, err)
    return sorted(jobs, key=lambda j: _job_number(j.path))


def jobs_without_results(sweep_dir: Path | str) -> list[Path]:
    """Job directories (those with a ``.hydra`` folder) that hold no ``results.json``: failed or still running."""
    return sorted((d.parent for d in Path(sweep_dir).rglob(".hydra")
                   if d.is_dir() and not (d.parent / "results.json").exists()), key=_job_number)


# ---- the flat baseline of a job that ran without one ----

_MATCH_KEYS = ("grid", "low_level")  # besides the tiles and the seed: what a flat result depends on


class Baselines:
    """Flat results for jobs without a flat stage: the job of the same track, seed, grid and flat learner, from the
    sweep's own jobs first, then from the ``--baseline`` files. A key a job did not record (a hand-written result)
    matches anything; a flat learner without a seed (value iteration) lends its result to other seeds when no job
    of the same seed has one."""

    def __init__(self, jobs: list[Job], extra: list[Job] = ()):
        self.pools = ([j for j in jobs if j.stage("flat") is not None],
                      [j for j in extra if j.stage("flat") is not None])

    @staticmethod
    def _matches(job: Job, flat_job: Job) -> int | None:
        """None: no match; else a rank (lower is better): 0 the same seed, 1 a flat learner that has no seed."""
        if job.tiles != flat_job.tiles:
            return None
        for key in _MATCH_KEYS:
            a, b = job.config.get(key), flat_job.config.get(key)
            if a is not None and b is not None and a != b:
                return None
        start_a, start_b = ((j.config.get("track") or {}).get("start") for j in (job, flat_job))
        if start_a is not None and start_b is not None and start_a != start_b:
            return None
        if job.seed is None or flat_job.seed is None or job.seed == flat_job.seed:
            return 0
        seeded = "seed" in (flat_job.config.get("low_level") or {})
        return None if seeded else 1

    def source(self, job: Job) -> Job | None:
        """The job whose flat result ``job`` uses (itself when it ran one), or None."""
        if job.stage("flat") is not None:
            return job
        for pool in self.pools:
            ranked = [(rank, k) for k, j in enumerate(pool) if (rank := self._matches(job, j)) is not None]
            if ranked:
                return pool[min(ranked)[1]]
        return None

    def for_job(self, job: Job) -> dict | None:
        source = self.source(job)
        return source.stage("flat") if source is not None else None

    def regret(self, job: Job) -> float | None:
        if "regret" in job.results:
            return job.results["regret"]
        return regret(job.stage("hrl"), self.for_job(job))

    def speedup(self, job: Job) -> float | None:
        if "speedup" in job.results:
            return job.results["speedup"]
        return speedup(job.stage("hrl"), self.for_job(job))

    def speedup_end_to_end(self, job: Job) -> float | None:
        """Flat CPU s / (abstract stage + lap controller CPU s): the job's own figure, else (a results.json written
        before it was recorded) from its HRL stage and the flat result it uses, its own or a borrowed one."""
        if job.results.get("speedup_end_to_end") is not None:
            return job.results["speedup_end_to_end"]
        return speedup_end_to_end(job.stage("hrl"), self.for_job(job))


def baseline_jobs(paths: list[Path | str]) -> list[Job]:
    jobs = []
    for path in map(Path, paths):
        if path.is_dir():
            jobs += load_jobs(path)
        else:
            jobs.append(Job(path.parent, json.loads(path.read_text())))
    return jobs


def library_of(hrl: dict | None) -> dict:
    return (hrl or {}).get("library") or {}


def controller_cpu(hrl: dict | None) -> float | None:
    """CPU seconds of the HRL stage's lap controller (its look-ahead included; ``evaluate.speedup_end_to_end``)."""
    hrl = hrl or {}
    return hrl.get("controller_cpu_s", hrl.get("drive_cpu_s"))


def model_cpu(hrl: dict | None) -> float | None:
    """CPU seconds of the DP's option model (the outcome tables of the track's contexts), built or loaded."""
    return ((hrl or {}).get("option_model") or {}).get("cpu_s")


def _partition_name(job: Job) -> str:
    """``"5x5x4"`` (or ``"5x5x4-airports-3x3x2-0.5m"``): from the HRL results, else from the job's config."""
    name = (job.stage("hrl") or {}).get("partition")
    if name:
        return name
    part = job.config.get("partition", {})
    return "x".join(str(part.get(k, "?")) for k in ("n_u", "n_h", "n_v"))


def finished_steps(stage: dict | None) -> int | None:
    return stage["steps"] if stage and stage.get("finished") and stage.get("steps") is not None else None


@dataclass
class Row:
    """One job's numbers, as every table reads them (``jobs.csv`` lists them all)."""

    job: Job
    track: str
    method: str
    seed: int | None
    partition: str
    hrl: dict | None
    flat: dict | None  # its own flat stage, or the one it borrows
    flat_from: str  # "own", the lending job's directory, or "" (none)
    regret: float | None
    speedup: float | None  # flat CPU s / abstract stage CPU s
    speedup_end_to_end: float | None = None  # flat CPU s / (abstract stage + lap controller CPU s)

    @property
    def n_tiles(self) -> int:
        return len(self.job.tiles)

    @property
    def closed(self) -> bool:
        return closes(self.job.tiles)

    @property
    def hrl_steps(self) -> int | None:
        return finished_steps(self.hrl)

    @property
    def flat_steps(self) -> int | None:
        return finished_steps(self.flat)


def make_rows(jobs: list[Job], baselines: Baselines) -> list[Row]:
    rows = []
    for job in jobs:
        # a job with neither a flat nor an HRL stage (a deep agent) has no flat baseline to borrow
        source = baselines.source(job) if job.stage("flat") is not None or job.stage("hrl") is not None else None
        flat_from = ("" if source is None else "own" if source is job else
                     source.path.name if source.path.parent == job.path.parent else str(source.path))
        rows.append(Row(job, job.track, job.method, job.seed, _partition_name(job), job.stage("hrl"),
                        source.stage("flat") if source is not None else None, flat_from,
                        baselines.regret(job) if job.stage("hrl") else None,
                        baselines.speedup(job) if job.stage("hrl") else None,
                        baselines.speedup_end_to_end(job) if job.stage("hrl") else None))
    return rows


def detect_kind(jobs: list[Job]) -> str:
    """``peers`` when a job has a peer stage, ``coarseness`` when partitions differ, ``tables`` when every track is a
    standard one, ``scaling`` when every track is a random one (``conf/track/random.yaml``) and one has
    ``SCALING_TILES`` tiles or more, ``transfer_random`` when every track is a random one, else ``transfer``."""
    if any(j.stage("peer") for j in jobs):
        return "peers"
    partitions = {_partition_name(j) for j in jobs if j.stage("hrl")}
    if len(partitions) > 1:
        return "coarseness"
    if jobs and all(j.tiles in TRACK_NAMES for j in jobs):
        return "tables"
    if jobs and all("n_tiles" in (j.config.get("track") or {}) for j in jobs):
        return "scaling" if max(len(j.tiles) for j in jobs) >= SCALING_TILES else "transfer_random"
    return "transfer"
