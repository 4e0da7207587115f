"""Table cells (their Markdown text and CSV values), ``Table`` (Markdown and CSV), the notes and columns every report
kind shares, and ``jobs.csv`` (``jobs_table``)."""

from __future__ import annotations

import csv
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ta_torch.report.jobs import (
    HRL_METHODS,
    NONE,
    NOT_FINISHED,
    OFF,
    Row,
    controller_cpu,
    finished_steps,
    library_of,
    method_label,
    model_cpu,
)
from ta_torch.report.stats import Stat, rows_with_hrl, stat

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
    "mebibytes": (lambda v: f"{v:.0f}", lambda v: f"{v:.0f}", 1),  # memory: 1 MiB = 2^20 bytes
}


def _sd_text(kind: str, sd: float) -> str:
    return {"steps": f"{sd:.1f}", "seconds": _num_seconds(sd), "percent": f"{100 * sd:.1f}", "times": f"{sd:.1f}",
            "count": f"{sd:,.0f}", "megabytes": f"{sd:.1f}",
            "mebibytes": f"{sd:.0f}"}[kind]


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
    return stat_cell(stat([finished_steps(s) for s in present]), "steps", NOT_FINISHED)


def finished_cell(stages: list[dict | None]) -> Cell:
    present = [s for s in stages if s is not None]
    done = sum(finished_steps(s) is not None for s in present)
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


# ---- what every table's notes and runs column say ----

END_TO_END_NOTE = ("Speed-up end to end: flat CPU s / (abstract-stage CPU s + lap controller CPU s), the controller's "
                   "look-ahead (options run ahead on the track at every tile entry) counted with the stage it serves. ")


def missing_methods_note(rows: list[Row]) -> str:
    """Which of the other learners a sweep that shows the DP's speed-up on its stored option model did not run."""
    ran = {r.method for r in rows}
    missing = [m for m in HRL_METHODS if m not in ran]
    if not missing or "dp" not in ran:
        return ""
    names = ", ".join(f"{method_label(m)} (method={m})" for m in missing)
    return f"Not run in this sweep: {names}; their speed-ups are not shown."


def borrowed_note(rows: list[Row]) -> str:
    borrowed = sorted({r.track for r in rows if r.flat_from not in ("", "own")})
    missing = sorted({r.track for r in rows_with_hrl(rows) if r.flat is None})
    parts = []
    if borrowed:
        parts.append(f"Regret and speed-ups of {_names(borrowed)} use the flat result of another job of the same "
                     "track and seed (or --baseline).")
    if missing:
        parts.append(f"No flat result for {_names(missing)}: run method=flat in the sweep, or pass --baseline.")
    return " ".join(parts)


def _names(tracks: list[str], most: int = 6) -> str:
    return ", ".join(tracks) if len(tracks) <= most else f"{len(tracks)} tracks"


def runs_cell(group: list[Row]) -> Cell:
    seeds = sorted({r.seed for r in group if r.seed is not None})
    text = str(len(group)) if len(seeds) < 2 else f"{len(group)} (seeds {compact(seeds)})"
    return Cell(text, (len(group),))


def compact(values: list[int]) -> str:
    """``0-4`` for consecutive integers, else a comma list."""
    if len(values) > 2 and values == list(range(values[0], values[-1] + 1)):
        return f"{values[0]}-{values[-1]}"
    return ",".join(str(v) for v in values)


def group_stat(group: list[Row], get: Callable[[Row], float | None], kind: str) -> Cell:
    return stat_cell(stat([get(r) for r in group]), kind)


def jobs_table(rows: list[Row]) -> Table:
    """Every job's own numbers, unaggregated (``jobs.csv``): what every other table is computed from."""
    out = []
    for r in rows:
        hrl, flat = r.hrl or {}, r.flat or {}
        out.append([plain(r.job.path.name), plain(r.track), plain(r.n_tiles), plain(r.closed), plain(r.method),
                    plain(r.seed), plain(r.job.flat_learner), plain(r.partition),
                    plain(hrl.get("steps") if r.hrl else OFF), plain(hrl.get("finished")), plain(hrl.get("cpu_s")),
                    plain(library_of(r.hrl).get("cpu_s")), plain(model_cpu(r.hrl)), plain(controller_cpu(r.hrl)),
                    plain(flat.get("steps") if r.flat else OFF), plain(flat.get("finished")), plain(flat.get("cpu_s")),
                    plain(r.flat_from or None), plain(r.regret), plain(r.speedup), plain(r.speedup_end_to_end)])
    return Table("Jobs", ["job", "track", "tiles", "closed", "method", "seed", "flat learner", "partition", "HRL steps",
                          "HRL finished", "abstract CPU s", "library CPU s", "option model CPU s",
                          "lap controller CPU s", "flat steps", "flat finished", "flat CPU s", "flat from", "regret",
                          "speed-up", "speed-up end to end"], out, "jobs.csv")
