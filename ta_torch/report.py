"""Reports over a Hydra sweep: the paper's Tables 1-2, the coarseness study and the transfer study.

    python -m ta_torch.report <multirun_dir> [--kind auto|tables|coarseness|transfer] [--baseline PATH ...]

reads every ``results.json`` under the sweep directory (one per job) and writes, into that directory,
``report_<kind>.md`` (Markdown tables, printed too) and one CSV per table (``table1_baseline.csv`` and
``table2_hrl.csv``; ``coarseness.csv`` and the plot ``coarseness.png``; ``transfer.csv``).

A lap that did not finish reads ``not finished``, never a number; a stage switched off reads ``off``. When a job
has no flat stage, its regret and speed-up use the flat result of the same track from another job of the sweep,
or from ``--baseline`` (a results.json, or a directory searched for them, e.g. the paper-tables sweep).

A sweep writes its report when it ends through the Hydra callback ``callbacks.SweepReport``.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import re
from dataclasses import dataclass
from pathlib import Path

from ta_torch.evaluate import regret, speedup
from ta_torch.track import STANDARD_TRACKS

log = logging.getLogger("ta_torch.report")

KINDS = ("tables", "coarseness", "transfer")
# The paper's Table 1 (baseline: steps, CPU s) and Table 2 (HRL: steps, CPU s, regret, speed-up).
PAPER_BASELINE = {"m1": (20, 600.0), "m2": (75, 3350.0), "m3": (100, 5910.0), "m4": (211, 24220.0)}
PAPER_HRL = {"m1": (23, 60.0, 0.13, 10.0), "m2": (94, 350.0, 0.20, 10.0), "m3": (122, 490.0, 0.18, 12.0),
             "m4": (261, 800.0, 0.19, 19.0)}
_TRACK_NAMES = {tiles: name for name, tiles in STANDARD_TRACKS.items()}
NOT_FINISHED, OFF, NONE = "not finished", "off", "-"


@dataclass
class Job:
    """One job of a sweep: its directory and its ``results.json``."""

    path: Path
    results: dict

    @property
    def tiles(self) -> str:
        return self.results["track"]

    @property
    def track(self) -> str:
        """The standard name (m1-m4) when the tiles are a standard track's, else the tile string."""
        return _TRACK_NAMES.get(self.tiles, self.tiles)

    def stage(self, name: str) -> dict | None:
        return self.results.get(name)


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


# ---- cells: each is (Markdown text, CSV value) ----

def _steps(stage: dict | None) -> tuple[str, object]:
    if stage is None:
        return OFF, OFF
    if not stage.get("finished") or stage.get("steps") is None:
        return NOT_FINISHED, NOT_FINISHED
    return str(stage["steps"]), stage["steps"]


def _seconds(value: float | None) -> tuple[str, object]:
    if value is None:
        return NONE, ""
    text = f"{value:.0f}" if value >= 100 else f"{value:.1f}" if value >= 1 else f"{value:.3f}"
    return text, round(value, 4)


def _percent(value: float | None) -> tuple[str, object]:
    return (NONE, "") if value is None else (f"{100 * value:.0f}%", round(value, 4))


def _times(value: float | None) -> tuple[str, object]:
    return (NONE, "") if value is None else (f"{value:.1f}x", round(value, 3))


def _plain(value) -> tuple[str, object]:
    return (NONE, "") if value is None else (str(value), value)


@dataclass
class Table:
    title: str
    headers: list[str]
    rows: list[list[tuple[str, object]]]
    csv_name: str
    note: str = ""

    def markdown(self) -> str:
        lines = [f"### {self.title}", ""]
        if self.note:
            lines += [self.note, ""]
        lines.append("| " + " | ".join(self.headers) + " |")
        lines.append("|" + "|".join("---" for _ in self.headers) + "|")
        lines += ["| " + " | ".join(cell[0] for cell in row) + " |" for row in self.rows]
        return "\n".join(lines) + "\n"

    def write_csv(self, folder: Path) -> Path:
        path = folder / self.csv_name
        with path.open("w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(self.headers)
            writer.writerows([[cell[1] for cell in row] for row in self.rows])
        return path


# ---- the flat baseline of a track, for jobs that ran without one ----

class Baselines:
    """Flat results by track tiles: from the jobs themselves, then from ``--baseline`` files."""

    def __init__(self, jobs: list[Job], extra: list[Job] = ()):
        self.flat: dict[str, dict] = {}
        for job in [*jobs, *extra]:
            if job.stage("flat") is not None:
                self.flat.setdefault(job.tiles, job.stage("flat"))

    def for_job(self, job: Job) -> dict | None:
        return job.stage("flat") or self.flat.get(job.tiles)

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


def _borrowed_note(jobs: list[Job], baselines: Baselines) -> str:
    borrowed = sorted({j.track for j in jobs if j.stage("flat") is None and baselines.for_job(j) is not None})
    return (f"Regret and speed-up of {', '.join(borrowed)} use a flat baseline from another job or --baseline."
            if borrowed else "")


def tables_report(jobs: list[Job], baselines: Baselines) -> list[Table]:
    """The paper's Table 1 (baseline) and Table 2 (HRL), ours beside the paper's numbers."""
    t1_rows = []
    for job in jobs:
        flat = job.stage("flat")
        if flat is None:
            continue
        paper = PAPER_BASELINE.get(job.track) if job.tiles in _TRACK_NAMES else None
        t1_rows.append([_plain(job.track), _steps(flat), _seconds(flat["cpu_s"]), _seconds(flat.get("wall_s")),
                        _plain(paper[0] if paper else None), _seconds(paper[1] if paper else None)])
    t2_rows = []
    for job in jobs:
        hrl = job.stage("hrl")
        if hrl is None:
            continue
        lib = _library(hrl)
        paper = PAPER_HRL.get(job.track) if job.tiles in _TRACK_NAMES else None
        t2_rows.append([
            _plain(job.track), _steps(hrl), _seconds(hrl["cpu_s"]), _seconds(lib.get("cpu_s")),
            _seconds(_model_cpu(hrl)), _plain(lib.get("loaded")), _percent(baselines.regret(job)),
            _times(baselines.speedup(job)),
            _plain(paper[0] if paper else None), _seconds(paper[1] if paper else None),
            _percent(paper[2] if paper else None), _times(paper[3] if paper else None),
        ])
    t1 = Table("Table 1: flat baseline", ["track", "steps", "CPU s", "wall s", "paper steps", "paper CPU s"],
               t1_rows, "table1_baseline.csv", "" if t1_rows else "The flat stage was off in every job.")
    t2 = Table("Table 2: HRL (termination approximation)",
               ["track", "steps", "CPU s (abstract stage)", "library CPU s", "option model CPU s", "library loaded",
                "regret", "speed-up",
                "paper steps", "paper CPU s", "paper regret", "paper speed-up"],
               t2_rows, "table2_hrl.csv",
               "Speed-up: flat CPU s / abstract-stage CPU s. The option library, and the DP's option model (every "
               "option's outcome from every entry node of each tile context the track uses), are built once and "
               "reused by every track. "
               + _borrowed_note(jobs, baselines))
    return [t1, t2]


def _partition_name(job: Job) -> str:
    """``"5x5x4"`` (or ``"5x5x4-airports-3x3x2-0.5m"``): from the HRL results, else from the job's config."""
    name = (job.stage("hrl") or {}).get("partition")
    if name:
        return name
    part = job.results.get("config", {}).get("partition", {})
    return "x".join(str(part.get(k, "?")) for k in ("n_u", "n_h", "n_v"))


def _goal_sets(job: Job) -> int | None:
    """The goal sets per region (the fine ones of an airports hierarchy)."""
    match = re.match(r"(\d+)x(\d+)x(\d+)", _partition_name(job))
    return math.prod(int(v) for v in match.groups()) if match else None


def _hierarchy(job: Job) -> str:
    return "airports" if "airports" in _partition_name(job) else "flat"


def _megabytes(value) -> tuple[str, object]:
    return (NONE, "") if value is None else (f"{value / 1e6:.1f}", round(value / 1e6, 3))


def coarseness_rows(jobs: list[Job], baselines: Baselines) -> list[dict]:
    """One dict per HRL job, sorted by the number of goal sets (the plot's input)."""
    rows = []
    for job in jobs:
        hrl = job.stage("hrl")
        if hrl is None:
            continue
        flat = baselines.for_job(job)
        model_bytes = ((hrl or {}).get("option_model") or {}).get("bytes")
        rows.append({
            "job": job, "track": job.track, "partition": _partition_name(job), "goal_sets": _goal_sets(job),
            "hierarchy": _hierarchy(job),
            "hrl": hrl, "hrl_steps": hrl["steps"] if hrl.get("finished") else None,
            "flat_steps": flat["steps"] if flat and flat.get("finished") else None,
            "library_cpu_s": _library(hrl).get("cpu_s"), "model_cpu_s": _model_cpu(hrl), "abstract_cpu_s": hrl["cpu_s"],
            "library_bytes": _library(hrl).get("bytes"), "model_bytes": model_bytes,
            "regret": baselines.regret(job),
        })
    return sorted(rows, key=lambda r: (r["hierarchy"] != "flat", r["goal_sets"] or 0, r["partition"]))


def coarseness_report(jobs: list[Job], baselines: Baselines) -> list[Table]:
    rows = coarseness_rows(jobs, baselines)
    tracks = sorted({r["track"] for r in rows})
    table_rows = [[_plain(r["partition"]), _plain(r["goal_sets"]), _plain(r["hierarchy"]), _steps(r["hrl"]),
                   _seconds(r["library_cpu_s"]), _megabytes(r["library_bytes"]), _seconds(r["model_cpu_s"]),
                   _megabytes(r["model_bytes"]), _seconds(r["abstract_cpu_s"]), _percent(r["regret"]),
                   _plain(r["flat_steps"]) if r["flat_steps"] is not None else (NONE, "")]
                  for r in rows]
    note = f"Track {', '.join(tracks)}. " + (_borrowed_note(jobs, baselines) if any(
        r["flat_steps"] is not None for r in rows) else "Regret needs a flat baseline of the same track: "
        "run with stages.flat=true, or pass --baseline.")
    note += (" Library MB: the option library file; option model MB: the outcome tables of the track's contexts "
             "(both on disk, 1 MB = 10^6 bytes).")
    return [Table("Coarseness of the termination-set partition",
                  ["partition", "goal sets", "hierarchy", "HRL steps", "library CPU s", "library MB",
                   "option model CPU s", "option model MB", "abstract CPU s", "regret", "flat steps"],
                  table_rows, "coarseness.csv", note)]


def transfer_report(jobs: list[Job], baselines: Baselines) -> list[Table]:
    rows, libraries = [], set()
    for job in jobs:
        hrl, flat = job.stage("hrl"), baselines.for_job(job)
        lib = _library(hrl)
        if lib.get("path"):
            libraries.add(lib["path"])
        rows.append([
            _plain(job.track), _plain(len(job.tiles)), _seconds(hrl["cpu_s"] if hrl else None), _steps(hrl),
            _seconds(flat["cpu_s"] if flat else None), _steps(flat), _plain(lib.get("loaded") if hrl else None),
            _plain(", ".join((hrl or {}).get("option_model", {}).get("built", [])) or NONE),
            _times(baselines.speedup(job)), _percent(baselines.regret(job)),
        ])
    if len(libraries) == 1:
        note = f"Every job used one option library: `{next(iter(libraries))}`."
    else:
        note = f"The jobs used {len(libraries)} option libraries: " + ", ".join(f"`{p}`" for p in sorted(libraries))
    return [Table("Transfer: one option library, many tracks",
                  ["track", "tiles", "abstract CPU s", "HRL steps", "flat CPU s", "flat steps", "library loaded",
                   "model contexts built", "speed-up", "regret"],
                  rows, "transfer.csv", note + " " + _borrowed_note(jobs, baselines))]


def detect_kind(jobs: list[Job]) -> str:
    """``coarseness`` when partitions differ, ``tables`` when every track is a standard one, else ``transfer``."""
    partitions = {_partition_name(j) for j in jobs if j.stage("hrl")}
    if len(partitions) > 1:
        return "coarseness"
    if jobs and all(j.tiles in _TRACK_NAMES for j in jobs):
        return "tables"
    return "transfer"


def _baseline_jobs(paths: list[Path | str]) -> list[Job]:
    jobs = []
    for path in map(Path, paths):
        if path.is_dir():
            jobs += load_jobs(path)
        else:
            jobs.append(Job(path.parent, json.loads(path.read_text())))
    return jobs


def write_report(sweep_dir: Path | str, kind: str = "auto", baseline: list[Path | str] = ()) -> Path:
    """Write ``report_<kind>.md`` and the CSVs (and the coarseness plot) into ``sweep_dir``; return the Markdown path.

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
    baselines = Baselines(jobs, _baseline_jobs(list(baseline)))
    tables = {"tables": tables_report, "coarseness": coarseness_report, "transfer": transfer_report}[kind](
        jobs, baselines)
    parts = [f"# {kind} report: {sweep_dir}", "", f"{len(jobs)} jobs with results."]
    missing = jobs_without_results(sweep_dir)
    if missing:
        parts.append(f"**{len(missing)} jobs have no results.json** (failed or still running): "
                     + ", ".join(d.name for d in missing))
    parts.append("")
    for table in tables:
        parts.append(table.markdown())
        table.write_csv(sweep_dir)
    if kind == "coarseness":
        from ta_torch.plots import coarseness_figure

        coarseness_figure(coarseness_rows(jobs, baselines), sweep_dir / "coarseness.png")
        parts.append("![coarseness](coarseness.png)\n")
    path = sweep_dir / f"report_{kind}.md"
    path.write_text("\n".join(parts))
    return path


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
