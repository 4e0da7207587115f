"""Reports over a Hydra sweep: the paper's Tables 1-2, the coarseness study, transfer, the random-track benchmark,
the paper's own pipeline and the deep-RL peers, each over any number of seeds.

    python -m ta_torch.report <multirun_dir> [--kind auto|tables|coarseness|transfer|transfer_random|paper_method|
                              peers] [--baseline PATH ...]

reads every ``results.json`` under the sweep directory (one per job) and writes, into that directory,
``report_<kind>.md`` (Markdown tables, printed too), one CSV per table, ``jobs.csv`` (one row per job, every number
the tables aggregate) and the kind's figure (``learners.png``, ``coarseness.png`` or ``transfer_random.png``; the
peers report is one table, ``peers.csv``, without a figure).

Jobs are grouped by what they ran: the track, the partition and the *method* (``conf/method``): the flat baseline
(``flat``; ``method=flat`` and ``method=flat_qlearning`` are told apart by their flat learner), the HRL stage with its
abstract learner, told apart by what the job recorded (``hrl.abstract``): ``dp`` (the DP on the stored option model),
``dp_simulated`` (the DP with ``precompute=false``) or ``qlearning`` (Algorithm 1), or a deep agent of the peer stage
(``dqn``, ``ppo``: ``peer.agent``).
The jobs of a group are its seeds: a cell over one job is that job's number; over several it reads
``mean ± sd (min-max)`` (sd: the sample standard deviation), and a ``finished`` column counts the laps that finished.
A lap that did not finish reads ``not finished``, never a number, and takes no part in a mean; a stage switched off
reads ``off``.

A job without a flat stage borrows the flat result of the job of the same track, seed, grid and flat learner (the
experiments run the flat baseline once per track and seed, in a job of its own), from the sweep, else from
``--baseline`` (a results.json, or a directory searched for them, e.g. the paper-tables sweep). A flat learner without
a seed (value iteration) may lend its result to every seed. Speed-up is the flat stage's CPU s over the abstract
stage's (SPEC section 6); every table that shows one abstract learner's speed-up shows every learner's the sweep ran,
each labelled, and names those it did not run.

A sweep writes its report when it ends through the Hydra callback ``callbacks.SweepReport``.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import re
import statistics
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ta_torch.evaluate import regret, speedup
from ta_torch.random_track import closes
from ta_torch.track import STANDARD_TRACKS

log = logging.getLogger("ta_torch.report")

KINDS = ("tables", "coarseness", "transfer", "transfer_random", "paper_method", "peers")
# The paper's Table 1 (baseline: steps, CPU s) and Table 2 (HRL: steps, CPU s, regret, speed-up).
PAPER_BASELINE = {"m1": (20, 600.0), "m2": (75, 3350.0), "m3": (100, 5910.0), "m4": (211, 24220.0)}
PAPER_HRL = {"m1": (23, 60.0, 0.13, 10.0), "m2": (94, 350.0, 0.20, 10.0), "m3": (122, 490.0, 0.18, 12.0),
             "m4": (261, 800.0, 0.19, 19.0)}
_TRACK_NAMES = {tiles: name for name, tiles in STANDARD_TRACKS.items()}
NOT_FINISHED, OFF, NONE, NOT_RUN = "not finished", "off", "-", "not run"
# What a job ran (conf/method/*.yaml), and its label in every table.
METHODS = {"flat": "flat baseline", "dp": "DP, stored option model", "dp_simulated": "DP, options simulated per run",
           "qlearning": "Algorithm 1", "dqn": "DQN (SB3)", "ppo": "PPO (SB3)"}
HRL_METHODS = ("dp", "dp_simulated", "qlearning")
PEER_METHODS = ("dqn", "ppo")  # the peer stage's agents (conf/peer)
# low_level._target_ (or the flat stage's recorded learner name) -> label
LEARNERS = {"ValueIteration": "value iteration", "QLearning": "Q-learning", "value_iteration": "value iteration",
            "qlearning": "Q-learning"}
LONG_TRACK_TILES = 40  # the transfer benchmark reports the speed-up on tracks of at least this many tiles apart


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
        if self.tiles in _TRACK_NAMES:
            return _TRACK_NAMES[self.tiles]
        track = self.config.get("track") or {}
        return track["name"] if "n_tiles" in track and track.get("name") else self.tiles

    @property
    def seed(self) -> int | None:
        return self.config.get("seed")

    @property
    def method(self) -> str:
        """Its abstract learner for a job with an HRL stage (``METHODS``; another learner's name as it recorded it),
        else the deep agent of its peer stage (``dqn``, ``ppo``), else ``flat`` (whichever its flat learner)."""
        hrl = self.stage("hrl")
        if hrl is None:
            peer = self.stage("peer")
            if peer is not None and self.stage("flat") is None:
                return str(peer.get("agent", "peer"))
            return "flat"
        abstract = hrl.get("abstract") or self.config.get("abstract") or {}
        name = abstract.get("name") or str(abstract.get("_target_", "?")).rsplit(".", 1)[-1]
        if name in ("dp", "AbstractDP"):
            return "dp" if abstract.get("precompute", True) else "dp_simulated"
        return "qlearning" if name in ("qlearning", "AbstractQLearning") else name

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


def _library(hrl: dict | None) -> dict:
    return (hrl or {}).get("library") or {}


def _model_cpu(hrl: dict | None) -> float | None:
    """CPU seconds of the DP's option model (the outcome tables of the track's contexts), built or loaded."""
    return ((hrl or {}).get("option_model") or {}).get("cpu_s")


def _partition_name(job: Job) -> str:
    """``"5x5x4"`` (or ``"5x5x4-airports-3x3x2-0.5m"``): from the HRL results, else from the job's config."""
    name = (job.stage("hrl") or {}).get("partition")
    if name:
        return name
    part = job.config.get("partition", {})
    return "x".join(str(part.get(k, "?")) for k in ("n_u", "n_h", "n_v"))


def _goal_sets(name: str) -> int | None:
    """The goal sets per region of a partition name (the fine ones of an airports hierarchy)."""
    match = re.match(r"(\d+)x(\d+)x(\d+)", name)
    return math.prod(int(v) for v in match.groups()) if match else None


def _hierarchy(name: str) -> str:
    """``"airports"`` for an airports hierarchy's partition name, else ``"flat"`` (a flat goal grid)."""
    return "airports" if "airports" in name else "flat"


def _bytes(hrl: dict | None, what: str) -> float | None:
    """Bytes on disk of the HRL stage's option library (``what="library"``) or option model."""
    return ((hrl or {}).get(what) or {}).get("bytes")


def _finished_steps(stage: dict | None) -> int | None:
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
    speedup: float | None

    @property
    def n_tiles(self) -> int:
        return len(self.job.tiles)

    @property
    def closed(self) -> bool:
        return closes(self.job.tiles)

    @property
    def hrl_steps(self) -> int | None:
        return _finished_steps(self.hrl)

    @property
    def flat_steps(self) -> int | None:
        return _finished_steps(self.flat)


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
                        baselines.speedup(job) if job.stage("hrl") else None))
    return rows


# ---- statistics over the seeds of a group ----

@dataclass
class Stat:
    """The values a group's jobs gave (laps not finished and missing stages left out) and how many jobs it has."""

    values: list[float]
    n: int

    @property
    def mean(self) -> float | None:
        return statistics.fmean(self.values) if self.values else None

    @property
    def sd(self) -> float | None:
        """The sample standard deviation (n - 1); None under two values."""
        return statistics.stdev(self.values) if len(self.values) > 1 else None

    @property
    def lo(self) -> float | None:
        return min(self.values) if self.values else None

    @property
    def hi(self) -> float | None:
        return max(self.values) if self.values else None


def stat(values: list[float | None]) -> Stat:
    return Stat([v for v in values if v is not None], len(values))


def percentile(values: list[float], q: float) -> float | None:
    """The ``q``-th percentile (0-100) by linear interpolation between order statistics (numpy's default)."""
    if not values:
        return None
    ordered = sorted(values)
    pos = (len(ordered) - 1) * q / 100
    lo = math.floor(pos)
    hi = min(lo + 1, len(ordered) - 1)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (pos - lo)


# ---- cells: Markdown text and CSV values ----

@dataclass
class Cell:
    """A table cell: its Markdown text and its CSV values (one, or mean, sd, min, max for a statistic)."""

    text: str
    values: tuple


STAT_SUFFIXES = ("", " sd", " min", " max")


def _num_steps(v: float) -> str:
    return f"{v:.0f}" if float(v).is_integer() else f"{v:.1f}"


def _num_seconds(v: float) -> str:
    return f"{v:.0f}" if v >= 100 else f"{v:.1f}" if v >= 1 else f"{v:.3f}"


def _num_percent(v: float) -> str:
    return f"{100 * v:.0f}%"


def _num_times(v: float) -> str:
    return f"{v:.1f}x"


FORMATS: dict[str, tuple[Callable[[float], str], Callable[[float], str], int]] = {
    # kind: (one value, a mean, CSV decimals)
    "steps": (_num_steps, lambda v: f"{v:.1f}", 2),
    "seconds": (_num_seconds, _num_seconds, 4),
    "percent": (_num_percent, lambda v: f"{100 * v:.1f}%", 4),
    "times": (_num_times, _num_times, 3),
    "count": (lambda v: f"{v:,.0f}", lambda v: f"{v:,.0f}", 1),  # environment steps: thousands separated
    "megabytes": (lambda v: f"{v:.1f}", lambda v: f"{v:.1f}", 3),  # 1 MB = 10^6 bytes
}


def _sd_text(kind: str, sd: float) -> str:
    return {"steps": f"{sd:.1f}", "seconds": _num_seconds(sd), "percent": f"{100 * sd:.1f}", "times": f"{sd:.1f}",
            "count": f"{sd:,.0f}", "megabytes": f"{sd:.1f}"}[kind]


def _megabytes(value: float | None) -> float | None:
    return None if value is None else value / 1e6


def stat_cell(s: Stat, kind: str, missing: str = NONE) -> Cell:
    """One job: its value (``missing`` if none); several: ``mean ± sd (min-max)`` over those with a value."""
    one, mean, digits = FORMATS[kind]
    if not s.values:
        return Cell(missing, (missing if missing != NONE else "", "", "", ""))
    values = (round(s.mean, digits), "" if s.sd is None else round(s.sd, digits), round(s.lo, digits),
              round(s.hi, digits))
    if s.lo == s.hi:  # one value, or all equal (the runs column says how many)
        return Cell(one(s.lo), values)
    ends = one if kind == "steps" else mean
    text = f"{mean(s.mean)} ± {_sd_text(kind, s.sd)} ({ends(s.lo).rstrip('%x')}-{ends(s.hi)})"
    return Cell(text, values)


def plain(value) -> Cell:
    return Cell(NONE, ("",)) if value is None else Cell(str(value), (value,))


def steps_cell(stages: list[dict | None]) -> Cell:
    """A group's lap steps: ``off`` when no job ran the stage, ``not finished`` when none finished."""
    present = [s for s in stages if s is not None]
    if not present:
        return Cell(OFF, (OFF, "", "", ""))
    return stat_cell(stat([_finished_steps(s) for s in present]), "steps", NOT_FINISHED)


def finished_cell(stages: list[dict | None]) -> Cell:
    present = [s for s in stages if s is not None]
    done = sum(_finished_steps(s) is not None for s in present)
    return Cell(f"{done}/{len(present)}", (f"{done}/{len(present)}",))


@dataclass
class Table:
    title: str
    headers: list[str]
    rows: list[list[Cell]]
    csv_name: str
    note: str = ""

    def markdown(self) -> str:
        lines = [f"### {self.title}", ""]
        if self.note.strip():
            lines += [" ".join(self.note.split()), ""]
        lines.append("| " + " | ".join(self.headers) + " |")
        lines.append("|" + "|".join("---" for _ in self.headers) + "|")
        lines += ["| " + " | ".join(cell.text for cell in row) + " |" for row in self.rows]
        return "\n".join(lines) + "\n"

    def write_csv(self, folder: Path) -> Path:
        """One column per plain cell; a statistic's header gets four: mean (the header itself), sd, min, max."""
        widths = [len(cell.values) for cell in self.rows[0]] if self.rows else [1] * len(self.headers)
        header = [h + (STAT_SUFFIXES[i] if w == 4 else "") for h, w in zip(self.headers, widths, strict=True)
                  for i in range(w)]
        path = folder / self.csv_name
        with path.open("w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(header)
            writer.writerows([[v for cell in row for v in cell.values] for row in self.rows])
        return path


# ---- grouping ----

def _groups(rows: list[Row], key: Callable[[Row], tuple]) -> dict[tuple, list[Row]]:
    """Rows by ``key``, in the order the keys first appear."""
    out: dict[tuple, list[Row]] = {}
    for row in rows:
        out.setdefault(key(row), []).append(row)
    return out


def _method_order(method: str) -> int:
    order = ["flat", *HRL_METHODS, *PEER_METHODS]
    return order.index(method) if method in order else len(order)


def _by_track_and_method(rows: list[Row]) -> dict[tuple, list[Row]]:
    groups = _groups(rows, lambda r: (r.track, r.method))
    tracks = list(dict.fromkeys(r.track for r in rows))
    return dict(sorted(groups.items(), key=lambda kv: (tracks.index(kv[0][0]), _method_order(kv[0][1]))))


def _hrl_rows(rows: list[Row]) -> list[Row]:
    return [r for r in rows if r.hrl is not None]


def _missing_methods_note(rows: list[Row]) -> str:
    """Which of the other learners a sweep that shows the DP's speed-up on its stored option model did not run."""
    ran = {r.method for r in rows}
    missing = [m for m in HRL_METHODS if m not in ran]
    if not missing or "dp" not in ran:
        return ""
    names = ", ".join(f"{method_label(m)} (method={m})" for m in missing)
    return f"Not run in this sweep: {names}; their speed-ups are not shown."


def _borrowed_note(rows: list[Row]) -> str:
    borrowed = sorted({r.track for r in rows if r.flat_from not in ("", "own")})
    missing = sorted({r.track for r in _hrl_rows(rows) if r.flat is None})
    parts = []
    if borrowed:
        parts.append(f"Regret and speed-up of {_names(borrowed)} use the flat result of another job of the same "
                     "track and seed (or --baseline).")
    if missing:
        parts.append(f"No flat result for {_names(missing)}: run method=flat in the sweep, or pass --baseline.")
    return " ".join(parts)


def _names(tracks: list[str], most: int = 6) -> str:
    return ", ".join(tracks) if len(tracks) <= most else f"{len(tracks)} tracks"


def _runs(group: list[Row]) -> Cell:
    seeds = sorted({r.seed for r in group if r.seed is not None})
    text = str(len(group)) if len(seeds) < 2 else f"{len(group)} (seeds {_compact(seeds)})"
    return Cell(text, (len(group),))


def _compact(values: list[int]) -> str:
    """``0-4`` for consecutive integers, else a comma list."""
    if len(values) > 2 and values == list(range(values[0], values[-1] + 1)):
        return f"{values[0]}-{values[-1]}"
    return ",".join(str(v) for v in values)


def _stat(group: list[Row], get: Callable[[Row], float | None], kind: str) -> Cell:
    return stat_cell(stat([get(r) for r in group]), kind)


# ---- the report kinds ----

def flat_table(rows: list[Row]) -> Table:
    """Table 1: the flat baseline per track and flat learner, from the jobs that ran it."""
    own = [r for r in rows if r.flat_from == "own"]
    out = []
    for (track, learner), group in _groups(own, lambda r: (r.track, r.job.flat_learner)).items():
        paper = PAPER_BASELINE.get(track) if group[0].job.tiles in _TRACK_NAMES else None
        flats = [r.flat for r in group]
        out.append([plain(track), plain(learner), _runs(group), finished_cell(flats), steps_cell(flats),
                    _stat(group, lambda r: r.flat["cpu_s"], "seconds"),
                    _stat(group, lambda r: r.flat.get("wall_s"), "seconds"),
                    plain(paper[0] if paper else None), stat_cell(stat([paper[1] if paper else None]), "seconds")])
    return Table("Table 1: flat baseline",
                 ["track", "flat learner", "runs", "finished", "steps", "CPU s", "wall s", "paper steps", "paper CPU s"],
                 out, "table1_baseline.csv", "" if out else "No job ran the flat stage.")


def hrl_table(rows: list[Row]) -> Table:
    """Table 2: the HRL lap per track and abstract learner, the paper's numbers beside."""
    out = []
    for (track, method), group in _by_track_and_method(_hrl_rows(rows)).items():
        paper = PAPER_HRL.get(track) if group[0].job.tiles in _TRACK_NAMES else None
        hrls = [r.hrl for r in group]
        loaded = sorted({str(_library(r.hrl).get("loaded")) for r in group})
        out.append([
            plain(track), plain(method_label(method)), _runs(group), finished_cell(hrls), steps_cell(hrls),
            _stat(group, lambda r: r.hrl["cpu_s"], "seconds"), _stat(group, lambda r: _library(r.hrl).get("cpu_s"),
                                                                      "seconds"),
            _stat(group, lambda r: _model_cpu(r.hrl), "seconds"), plain(", ".join(loaded)),
            _stat(group, lambda r: r.hrl.get("drive_cpu_s"), "seconds"),
            _stat(group, lambda r: r.regret, "percent"), _stat(group, lambda r: r.speedup, "times"),
            plain(paper[0] if paper else None), stat_cell(stat([paper[1] if paper else None]), "seconds"),
            stat_cell(stat([paper[2] if paper else None]), "percent"),
            stat_cell(stat([paper[3] if paper else None]), "times"),
        ])
    note = "Speed-up: flat CPU s / abstract-stage CPU s, per learner (SPEC section 6: learning time). The HRL lap's "
    note += ("controller runs options ahead on the track at every tile entry (controller.lookahead): its CPU time "
             "is the lap CPU s column, not part of the speed-up. ")
    note += "The option library is learned once and reused "
    note += "by every track: its time is not in the abstract stage. "
    if any(r.method == "dp" for r in rows):
        note += ("Neither is the DP's option model (every option's outcome from every entry node of each tile "
                 "context, built once per library) in the abstract stage of `DP, stored option model`; `DP, options "
                 "simulated per run` pays for its option runs in every run. ")
    note += _missing_methods_note(rows) + " " + _borrowed_note(rows)
    return Table("Table 2: HRL (termination approximation)",
                 ["track", "abstract learner", "runs", "finished", "steps", "CPU s (abstract stage)", "library CPU s",
                  "option model CPU s", "library loaded", "lap CPU s (controller)", "regret", "speed-up",
                  "paper steps", "paper CPU s", "paper regret", "paper speed-up"],
                 out, "table2_hrl.csv", note)


def learners_table(rows: list[Row]) -> Table:
    """Per track, the regret and speed-up of every abstract learner side by side (``not run`` where a learner did
    not run on the track), and the flat CPU time they are measured against."""
    hrl = _hrl_rows(rows)
    methods = [m for m in HRL_METHODS] + sorted({r.method for r in hrl} - set(HRL_METHODS))
    out = []
    for track, group in _groups(hrl, lambda r: (r.track,)).items():
        by_method = _groups(group, lambda r: (r.method,))
        flat_cpu = stat([r.flat["cpu_s"] if r.flat else None for r in _unique_flats(group)])
        cells = [plain(track[0]), stat_cell(flat_cpu, "seconds")]
        for m in methods:
            g = by_method.get((m,))
            cells += ([_stat(g, lambda r: r.regret, "percent"), _stat(g, lambda r: r.speedup, "times")] if g else
                      [Cell(NOT_RUN, ("", "", "", "")), Cell(NOT_RUN, ("", "", "", ""))])
        out.append(cells)
    headers = ["track", "flat CPU s"]
    for m in methods:
        headers += [f"regret ({method_label(m)})", f"speed-up ({method_label(m)})"]
    note = ("Speed-up of each abstract learner over the same flat baseline (flat CPU s / abstract-stage CPU s). "
            + _missing_methods_note(rows))
    return Table("Abstract learners side by side", headers, out, "learners.csv", note)


def _unique_flats(group: list[Row]) -> list[Row]:
    """One row per flat result the group's rows use (a baseline lent to three learners counts once)."""
    seen, out = set(), []
    for r in group:
        key = r.flat_from if r.flat_from != "own" else str(r.job.path)
        if key not in seen:
            seen.add(key)
            out.append(r)
    return out


def tables_report(rows: list[Row]) -> list[Table]:
    """The paper's Table 1 (baseline) and Table 2 (HRL), ours beside the paper's numbers, and the learners."""
    return [flat_table(rows), hrl_table(rows), learners_table(rows)]


def coarseness_rows(rows: list[Row]) -> list[dict]:
    """One dict per (partition, abstract learner), over its seeds, sorted by the number of goal sets (the plot's
    input: means, sds, and None for a lap that never finished)."""
    out = []
    for (partition, method), group in _groups(_hrl_rows(rows), lambda r: (r.partition, r.method)).items():
        steps = stat([r.hrl_steps for r in group])
        lib, model, abstract = (stat([get(r) for r in group]) for get in (
            lambda r: _library(r.hrl).get("cpu_s"), lambda r: _model_cpu(r.hrl), lambda r: r.hrl["cpu_s"]))
        flat = stat([r.flat_steps for r in group])
        size, model_size = (stat([_bytes(r.hrl, what) for r in group]) for what in ("library", "option_model"))
        out.append({
            "group": group, "track": group[0].track, "partition": partition, "method": method,
            "hierarchy": _hierarchy(partition), "library_bytes": size.mean, "model_bytes": model_size.mean,
            "goal_sets": _goal_sets(partition), "hrl_steps": steps.mean, "hrl_steps_sd": steps.sd,
            "flat_steps": flat.mean, "library_cpu_s": lib.mean, "library_cpu_s_sd": lib.sd, "model_cpu_s": model.mean,
            "abstract_cpu_s": abstract.mean, "abstract_cpu_s_sd": abstract.sd,
        })
    return sorted(out, key=lambda r: (r["hierarchy"] != "flat", r["goal_sets"] or 0, r["partition"],
                                      _method_order(r["method"])))


def coarseness_report(rows: list[Row]) -> list[Table]:
    table_rows = []
    for c in coarseness_rows(rows):
        group = c["group"]
        hrls = [r.hrl for r in group]
        table_rows.append([
            plain(c["partition"]), plain(c["goal_sets"]), plain(c["hierarchy"]), plain(method_label(c["method"])),
            _runs(group), finished_cell(hrls), steps_cell(hrls),
            _stat(group, lambda r: _library(r.hrl).get("cpu_s"), "seconds"),
            _stat(group, lambda r: _megabytes(_bytes(r.hrl, "library")), "megabytes"),
            _stat(group, lambda r: _model_cpu(r.hrl), "seconds"),
            _stat(group, lambda r: _megabytes(_bytes(r.hrl, "option_model")), "megabytes"),
            _stat(group, lambda r: r.hrl["cpu_s"], "seconds"),
            _stat(group, lambda r: r.regret, "percent"),
            stat_cell(stat([r.flat_steps for r in _unique_flats(group)]), "steps"),
        ])
    tracks = sorted({r.track for r in _hrl_rows(rows)})
    note = f"Track {', '.join(tracks)}. " + (_borrowed_note(rows) if any(r.flat for r in rows) else
                                             "Regret needs a flat baseline of the same track: run method=flat or "
                                             "stages.flat=true, or pass --baseline.")
    note += (" Library MB: the option library file; option model MB: the outcome tables of the track's contexts "
             "(both on disk, 1 MB = 10^6 bytes).")
    return [Table("Coarseness of the termination-set partition",
                  ["partition", "goal sets", "hierarchy", "abstract learner", "runs", "finished", "HRL steps",
                   "library CPU s", "library MB", "option model CPU s", "option model MB", "abstract CPU s", "regret",
                   "flat steps"],
                  table_rows, "coarseness.csv", note)]


def _transfer_rows(rows: list[Row], extra: Callable[[Row], list[Cell]] = lambda r: []) -> list[list[Cell]]:
    out = []
    hrl = _hrl_rows(rows)
    hrl_tracks = {r.track for r in hrl}
    shown = hrl + [r for r in rows if r.hrl is None and r.track not in hrl_tracks]  # flat-only tracks: one row
    for (track, method), group in _by_track_and_method(shown).items():
        hrls = [r.hrl for r in group]
        flats = [r.flat for r in _unique_flats(group)]
        built = sorted({c for r in group for c in ((r.hrl or {}).get("option_model") or {}).get("built", [])})
        loaded = sorted({str(_library(r.hrl).get("loaded")) for r in group if r.hrl})
        out.append([
            plain(track), plain(group[0].n_tiles), *extra(group[0]),
            plain(method_label(method) if method != "flat" else OFF), _runs(group),
            finished_cell(hrls) if group[0].hrl else Cell(OFF, (OFF,)),
            steps_cell(hrls), _stat(group, lambda r: r.hrl["cpu_s"] if r.hrl else None, "seconds"),
            steps_cell(flats), stat_cell(stat([f["cpu_s"] if f else None for f in flats]), "seconds"),
            _stat(group, lambda r: r.speedup, "times"), _stat(group, lambda r: r.regret, "percent"),
            plain(", ".join(loaded) or None), plain(", ".join(built) or NONE),
        ])
    return out


def transfer_report(rows: list[Row]) -> list[Table]:
    libraries = sorted({_library(r.hrl)["path"] for r in _hrl_rows(rows) if _library(r.hrl).get("path")})
    if len(libraries) == 1:
        note = f"Every job used one option library: `{libraries[0]}`."
    else:
        note = f"The jobs used {len(libraries)} option libraries: " + ", ".join(f"`{p}`" for p in libraries)
    table = Table("Transfer: one option library, many tracks",
                  ["track", "tiles", "abstract learner", "runs", "finished", "HRL steps", "abstract CPU s",
                   "flat steps", "flat CPU s", "speed-up", "regret", "library loaded", "model contexts built"],
                  _transfer_rows(rows), "transfer.csv",
                  note + " " + _missing_methods_note(rows) + " " + _borrowed_note(rows))
    return [table, learners_table(rows)]


def random_track_rows(rows: list[Row]) -> dict[tuple[str, str], dict]:
    """Per (track, abstract learner): the means over its seeds (regret over the seeds whose laps finished), the
    track's tiles, and whether every seed finished (the benchmark's summary and figure read these)."""
    out = {}
    for (track, method), group in _by_track_and_method(_hrl_rows(rows)).items():
        out[(track, method)] = {
            "track": track, "method": method, "n_tiles": group[0].n_tiles, "runs": len(group),
            "finished": all(r.hrl_steps is not None for r in group),
            "regret": stat([r.regret for r in group]), "abstract_cpu_s": stat([r.hrl["cpu_s"] for r in group]),
            "speedup": stat([r.speedup for r in group]),
        }
    return out


def _summary_cells(values: list[float], kind: str, with_min: bool = False) -> list[Cell]:
    _, fmt, digits = FORMATS[kind]
    picks = [statistics.fmean(values) if values else None, percentile(values, 90), max(values, default=None)]
    if with_min:
        picks.append(min(values, default=None))
    return [Cell(NONE, ("",)) if v is None else Cell(fmt(v), (round(v, digits),)) for v in picks]


def transfer_random_report(rows: list[Row]) -> list[Table]:
    per_track = Table("Random tracks, per track and abstract learner",
                      ["track", "tiles", "kind", "abstract learner", "runs", "finished", "HRL steps", "abstract CPU s",
                       "flat steps", "flat CPU s", "speed-up", "regret", "library loaded", "model contexts built"],
                      _transfer_rows(rows, lambda r: [plain("lap" if r.closed else "course")]),
                      "transfer_random.csv", _missing_methods_note(rows) + " " + _borrowed_note(rows))
    tracks = random_track_rows(rows)
    summary = []
    for method in [m for m in HRL_METHODS if any(k[1] == m for k in tracks)] + sorted(
            {k[1] for k in tracks} - set(HRL_METHODS)):
        for subset, keep in (("all", lambda t: True), (f">= {LONG_TRACK_TILES} tiles",
                                                       lambda t: t["n_tiles"] >= LONG_TRACK_TILES)):
            chosen = [t for (_, m), t in tracks.items() if m == method and keep(t)]
            if not chosen:
                continue
            done = sum(t["finished"] for t in chosen)
            summary.append([
                plain(method_label(method)), plain(subset), plain(len(chosen)), plain(f"{done}/{len(chosen)}"),
                *_summary_cells([t["regret"].mean for t in chosen if t["regret"].mean is not None], "percent"),
                *_summary_cells([t["abstract_cpu_s"].mean for t in chosen if t["abstract_cpu_s"].mean is not None],
                                "seconds"),
                *_summary_cells([t["speedup"].mean for t in chosen if t["speedup"].mean is not None], "times",
                                with_min=True),
            ])
    note = ("Each track counts once: its value is the mean over its seeds (regret over the seeds whose laps finished); "
            "then the mean, the 90th percentile (linear interpolation) and the max over tracks, and for the speed-up "
            "also the min. `tracks finished`: tracks on which every seed's HRL lap finished. "
            + _missing_methods_note(rows))
    headers = ["abstract learner", "subset", "tracks", "tracks finished", "regret mean", "regret p90", "regret max",
               "abstract CPU s mean", "abstract CPU s p90", "abstract CPU s max",
               "speed-up mean", "speed-up p90", "speed-up max", "speed-up min"]
    return [per_track, Table("Summary over tracks", headers, summary, "transfer_random_summary.csv", note)]


def paper_method_report(rows: list[Row]) -> list[Table]:
    """Tables 1-2 and the learners, then Algorithm 1 against the paper's regret and speed-up on m1-m4."""
    out = []
    for (track, method), group in _by_track_and_method(_hrl_rows(rows)).items():
        paper = PAPER_HRL.get(track) if group[0].job.tiles in _TRACK_NAMES else None
        if method != "qlearning" or paper is None:
            continue
        reg, spd = stat([r.regret for r in group]), stat([r.speedup for r in group])
        # a lap that did not finish has no regret: it never meets the paper's
        meets_regret = sum(r.regret is not None and r.regret <= paper[2] for r in group)
        meets_speedup = sum(r.speedup is not None and r.speedup >= paper[3] for r in group)
        def verdict(ok: bool, k: int, n: int = len(group)) -> Cell:
            text = f"{'yes' if ok else 'no'} ({k}/{n} runs)"
            return Cell(text, (text,))

        out.append([
            plain(track), plain(", ".join(sorted({r.job.flat_learner for r in group}))),
            _runs(group), finished_cell([r.hrl for r in group]), stat_cell(reg, "percent"),
            stat_cell(stat([paper[2]]), "percent"),
            verdict(reg.mean is not None and reg.mean <= paper[2] and len(reg.values) == len(group), meets_regret),
            stat_cell(spd, "times"), stat_cell(stat([paper[3]]), "times"),
            verdict(spd.mean is not None and spd.mean >= paper[3], meets_speedup),
        ])
    learners = sorted({r.job.flat_learner for r in _hrl_rows(rows)})
    note = ("Algorithm 1's HRL lap against the flat baseline of the same track and seed, measured as the paper did: "
            "speed-up = flat CPU s / Algorithm 1's abstract-stage CPU s (the option library learned once before the "
            "jobs). A verdict reads the mean over runs (for regret, only when every run finished), and counts the "
            "runs that meet the paper's number on their own.")
    if learners != ["Q-learning"]:
        note += f" The flat learner here is {', '.join(learners) or 'unknown'}, not the paper's Q-learning."
    headers = ["track", "flat learner", "runs", "finished", "regret", "paper regret", "regret at most the paper's",
               "speed-up", "paper speed-up", "speed-up at least the paper's"]
    table = Table("The paper's method against the paper", headers, out, "paper_method.csv", note)
    return [flat_table(rows), hrl_table(rows), table]


# ---- the peers report: deep RL beside flat and hierarchical learning ----

PEER_ROWS = ("value iteration (flat)", "HRL", "Q-learning (flat)", "dqn", "ppo")  # the peers table's row order


@dataclass
class PeerGroup:
    """One row of the peers table: a track and what ran on it, over the sweep's jobs (``runs``: one dict per lap,
    with ``steps``, ``finished``, ``cpu_s``; a deep agent's seeds are its runs)."""

    track: str
    method: str
    stage: str  # "flat", "hrl" or "peer": the stage of the jobs it reads
    rows: list[Row]
    runs: list[dict]
    env_steps: list[float | None]


def _hrl_name(method: str) -> str:
    """The peers table's name of an HRL stage: ``HRL``, its abstract learner named unless it is the DP on the stored
    option model (the peers experiment's ``method=dp``)."""
    return "HRL" if method == "dp" else f"HRL, {method_label(method)}"


def _flat_env_steps(flat: dict) -> float | None:
    """Q-learning counts its transitions (``updates``); value iteration simulates each node's 9 actions once."""
    if (flat.get("learner") or {}).get("name") == "qlearning" or "updates" in flat:
        return flat.get("updates")
    return 9 * flat["nodes"] if "nodes" in flat else None


def peers_groups(rows: list[Row]) -> list[PeerGroup]:
    """The peers table's rows: per track, each flat learner that ran its own flat stage, each HRL stage (by abstract
    learner), each deep agent; in ``PEER_ROWS`` order within a track, m1-m4 first."""
    groups: dict[tuple[str, str], PeerGroup] = {}

    def add(row: Row, method: str, stage: str, runs: list[dict], env_steps: list[float | None]) -> None:
        group = groups.setdefault((row.track, method), PeerGroup(row.track, method, stage, [], [], []))
        group.rows.append(row)
        group.runs += runs
        group.env_steps += env_steps

    for r in rows:
        flat, peer = r.job.stage("flat"), r.job.stage("peer")
        if flat is not None:  # its own flat stage (a borrowed one is the lender's row)
            add(r, f"{r.job.flat_learner} (flat)", "flat", [flat], [_flat_env_steps(flat)])
        if r.hrl is not None:
            add(r, _hrl_name(r.method), "hrl", [r.hrl], [None])  # library and model: the simulator as a model
        if peer is not None:
            add(r, str(peer.get("agent", "peer")), "peer", list(peer["runs"]),
                [run.get("env_steps") for run in peer["runs"]])
    order = {m: i for i, m in enumerate(PEER_ROWS)}
    tracks = list(dict.fromkeys(r.track for r in rows))
    return sorted(groups.values(), key=lambda g: (
        g.track not in STANDARD_TRACKS, g.track if g.track in STANDARD_TRACKS else "", tracks.index(g.track),
        order.get(g.method, len(order)), g.method))  # m1-m4 by name, then the other tracks as the sweep ran them


def _predict_cell(runs: list[dict]) -> Cell:
    """SB3's plain ``predict(deterministic=True)`` laps of a deep agent: ``finished/runs: their steps``."""
    plain_laps = [run["predict"] for run in runs if "predict" in run]
    if not plain_laps:
        return Cell(NONE, ("",))
    done = [s for s in (_finished_steps(p) for p in plain_laps) if s is not None]
    steps = stat_cell(stat(done), "steps")
    text = f"{len(done)}/{len(plain_laps)}" + (f": {steps.text}" if done else "")
    return Cell(text, (f"{len(done)}/{len(plain_laps)}",))


def _budget_cell(peers: list[dict]) -> Cell:
    budgets = {(b["env_steps"], b["cpu_s"]) for b in (p.get("budget") for p in peers) if b}
    if not budgets:
        return Cell(NONE, ("",))
    text = "; ".join(f"{steps:,} steps, {cpu:.0f} s" for steps, cpu in sorted(budgets))
    return Cell(text, (";".join(f"{steps};{cpu}" for steps, cpu in sorted(budgets)),))


def peers_report(rows: list[Row]) -> list[Table]:
    """The peers table (issue 13): lap steps (or not finished), laps finished, environment steps and CPU seconds per
    track and method (DQN, PPO, flat Q-learning, flat value iteration and the HRL stage, its option library's and
    option model's CPU time in columns of their own), the deep agents' budgets and SB3's plain ``predict`` laps, and
    the HRL stage's regret and speed-up over the flat baseline of its own flat learner (``Baselines``)."""
    table_rows, sources = [], {}
    for g in peers_groups(rows):
        hrl_rows = g.rows if g.stage == "hrl" else []
        peers = [r.job.stage("peer") for r in g.rows] if g.stage == "peer" else []
        for peer in peers:
            if (peer.get("config") or {}).get("source"):
                sources[g.method] = peer["config"]["source"]
        table_rows.append([
            plain(g.track), plain(g.method), steps_cell(g.runs), finished_cell(g.runs),
            stat_cell(stat(g.env_steps), "count"), stat_cell(stat([run.get("cpu_s") for run in g.runs]), "seconds"),
            stat_cell(stat([_library(r.hrl).get("cpu_s") for r in hrl_rows]), "seconds"),
            stat_cell(stat([_model_cpu(r.hrl) for r in hrl_rows]), "seconds"),
            stat_cell(stat([r.regret for r in hrl_rows]), "percent"),
            stat_cell(stat([r.speedup for r in hrl_rows]), "times"),
            _budget_cell(peers), _predict_cell(g.runs if peers else []),
        ])
    note = ("Lap steps: the greedy lap from the SPEC start state (over the laps that finished). CPU s: process CPU of "
            "learning (per seed for the deep agents; the HRL row is the abstract stage, its option library and option "
            "model are the next columns). Environment steps: transitions the learner took (Q-learning's updates, the "
            "deep agents' steps per seed); value iteration's are the simulated node-action pairs (9 x nodes, once "
            "each); HRL's library and model are learned from the simulator as a model, not counted. Regret and "
            "speed-up: the HRL lap against the flat baseline of the same track, seed and flat learner (the library's "
            "learner). The deep agents' laps follow the rule of every greedy policy here (a stopped car may not stay "
            "stopped, nor speed up straight into a wall); the last column is SB3's plain predict(deterministic=True) "
            "from the same start.")
    if sources:
        note += " Hyper-parameters: " + "; ".join(f"{m}: {src}" for m, src in sorted(sources.items())) + "."
    note += " " + _borrowed_note(rows)
    return [Table("Peers: deep RL beside flat and hierarchical learning",
                  ["track", "method", "lap steps", "laps finished", "env steps", "CPU s", "library CPU s",
                   "option model CPU s", "regret", "speed-up", "budget (per seed)", "SB3 predict laps finished"],
                  table_rows, "peers.csv", note)]


def detect_kind(jobs: list[Job]) -> str:
    """``peers`` when a job has a peer stage, ``coarseness`` when partitions differ, ``tables`` when every track is a
    standard one, ``transfer_random`` when every track is a random one (``conf/track/random.yaml``), else
    ``transfer``."""
    if any(j.stage("peer") for j in jobs):
        return "peers"
    partitions = {_partition_name(j) for j in jobs if j.stage("hrl")}
    if len(partitions) > 1:
        return "coarseness"
    if jobs and all(j.tiles in _TRACK_NAMES for j in jobs):
        return "tables"
    if jobs and all("n_tiles" in (j.config.get("track") or {}) for j in jobs):
        return "transfer_random"
    return "transfer"


def _baseline_jobs(paths: list[Path | str]) -> list[Job]:
    jobs = []
    for path in map(Path, paths):
        if path.is_dir():
            jobs += load_jobs(path)
        else:
            jobs.append(Job(path.parent, json.loads(path.read_text())))
    return jobs


def jobs_table(rows: list[Row]) -> Table:
    """Every job's own numbers, unaggregated (``jobs.csv``): what every other table is computed from."""
    out = []
    for r in rows:
        hrl, flat = r.hrl or {}, r.flat or {}
        out.append([plain(r.job.path.name), plain(r.track), plain(r.n_tiles), plain(r.closed), plain(r.method),
                    plain(r.seed), plain(r.job.flat_learner), plain(r.partition),
                    plain(hrl.get("steps") if r.hrl else OFF), plain(hrl.get("finished")), plain(hrl.get("cpu_s")),
                    plain(_library(r.hrl).get("cpu_s")), plain(_model_cpu(r.hrl)),
                    plain(flat.get("steps") if r.flat else OFF), plain(flat.get("finished")), plain(flat.get("cpu_s")),
                    plain(r.flat_from or None), plain(r.regret), plain(r.speedup)])
    return Table("Jobs", ["job", "track", "tiles", "closed", "method", "seed", "flat learner", "partition", "HRL steps",
                          "HRL finished", "abstract CPU s", "library CPU s", "option model CPU s", "flat steps",
                          "flat finished", "flat CPU s", "flat from", "regret", "speed-up"], out, "jobs.csv")


def write_report(sweep_dir: Path | str, kind: str = "auto", baseline: list[Path | str] = ()) -> Path:
    """Write ``report_<kind>.md``, the CSVs and the kind's figure into ``sweep_dir``; return the Markdown path.

    Raises:
        FileNotFoundError: no job under ``sweep_dir`` has a results.json.
        ValueError: an unknown ``kind``.
    """
    sweep_dir = Path(sweep_dir)
    jobs = load_jobs(sweep_dir)
    if not jobs:
        raise FileNotFoundError(f"no results.json under {sweep_dir}; pass the sweep directory (hydra.sweep.dir)")
    if kind == "auto":
        kind = detect_kind(jobs)
    if kind not in KINDS:
        raise ValueError(f"report kind {kind!r} is unknown; choose one of auto, {', '.join(KINDS)}")
    rows = make_rows(jobs, Baselines(jobs, _baseline_jobs(list(baseline))))
    tables = {"tables": tables_report, "coarseness": coarseness_report, "transfer": transfer_report,
              "transfer_random": transfer_random_report, "paper_method": paper_method_report,
              "peers": peers_report}[kind](rows)
    seeds = sorted({r.seed for r in rows if r.seed is not None})
    parts = [f"# {kind} report: {sweep_dir}", "",
             f"{len(jobs)} jobs with results" + (f", seeds {_compact(seeds)}." if seeds else ".")
             + " A cell over several runs reads mean ± sd (min-max); a lap not finished is never a number."]
    missing = jobs_without_results(sweep_dir)
    if missing:
        parts.append(f"**{len(missing)} jobs have no results.json** (failed or still running): "
                     + ", ".join(d.name for d in missing))
    parts.append("")
    for table in tables:
        parts.append(table.markdown())
        table.write_csv(sweep_dir)
    jobs_table(rows).write_csv(sweep_dir)
    parts.append(_figure(kind, rows, sweep_dir))
    path = sweep_dir / f"report_{kind}.md"
    path.write_text("\n".join(parts))
    return path


def _figure(kind: str, rows: list[Row], sweep_dir: Path) -> str:
    """Draw the kind's figure into ``sweep_dir``; its Markdown link ("" when there is nothing to draw)."""
    from ta_torch import plots  # matplotlib only when a report is written

    if kind == "peers":  # one table, no figure
        return ""
    if kind == "coarseness":
        plots.coarseness_figure(coarseness_rows(rows), sweep_dir / "coarseness.png")
        return "![coarseness](coarseness.png)\n"
    if kind == "transfer_random":
        if not _hrl_rows(rows):
            return ""
        plots.transfer_random_figure(list(random_track_rows(rows).values()), sweep_dir / "transfer_random.png",
                                     labels=METHODS)
        return "![transfer_random](transfer_random.png)\n"
    groups = [{"track": track, "method": method, "regret": stat([r.regret for r in group]),
               "speedup": stat([r.speedup for r in group])}
              for (track, method), group in _by_track_and_method(_hrl_rows(rows)).items()]
    if not groups:
        return ""
    plots.learners_figure(groups, sweep_dir / "learners.png", labels=METHODS)
    return "![learners](learners.png)\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m ta_torch.report", description=__doc__.split("\n\n")[0])
    parser.add_argument("sweep_dir", type=Path, help="a Hydra multirun directory (hydra.sweep.dir)")
    parser.add_argument("--kind", default="auto", choices=("auto", *KINDS))
    parser.add_argument("--baseline", action="append", default=[], type=Path,
                        help="a results.json or a directory of them with flat results, for jobs without one")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        path = write_report(args.sweep_dir, args.kind, args.baseline)
    except (FileNotFoundError, ValueError) as err:
        parser.error(str(err))
    print(path.read_text())
    print(f"written: {path}")


if __name__ == "__main__":
    main()
