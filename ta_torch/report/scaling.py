"""The scaling report kind (``conf/experiment/scaling.yaml``): per track size and kind (lap, course) the CPU time and
peak memory of each stage, regret, speed-up and speed-up end to end, and the least-squares slope of each quantity against the number of
tiles on log-log axes (``loglog_fit``; ``scaling_series`` feeds ``plots.scaling_figure``)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

from ta_torch.report.jobs import NOT_RUN, Row, controller_cpu, model_cpu
from ta_torch.report.stats import group_rows, rows_with_hrl, stat
from ta_torch.report.tables import END_TO_END_NOTE, Cell, Table, borrowed_note, compact, plain, stat_cell


class Fit(NamedTuple):
    """``log y = intercept + slope log x`` (natural logs), fitted by least squares over ``n`` points."""

    slope: float
    intercept: float
    n: int

    def at(self, x: float) -> float:
        return math.exp(self.intercept) * x ** self.slope


def loglog_fit(points: list[tuple[float, float | None]]) -> Fit | None:
    """The least-squares line through ``(log x, log y)`` of the points with ``x, y > 0``; None when fewer than two
    distinct ``x`` remain (no slope to fit).

    Args:
        points: ``(x, y)`` pairs; a ``y`` of None (a stage that did not run) is left out.
    """
    logs = [(math.log(x), math.log(y)) for x, y in points if y is not None and x > 0 and y > 0]
    if len({lx for lx, _ in logs}) < 2:
        return None
    n = len(logs)
    mx, my = sum(lx for lx, _ in logs) / n, sum(ly for _, ly in logs) / n
    sxx = sum((lx - mx) ** 2 for lx, _ in logs)
    sxy = sum((lx - mx) * (ly - my) for lx, ly in logs)
    slope = sxy / sxx
    return Fit(slope, my - slope * mx, n)


class Metric(NamedTuple):
    """One quantity of the scaling report: its column, its figure panel and how a job gives it."""

    label: str
    panel: str  # "cpu" (seconds) or "memory" (MiB)
    stage: str  # "flat": read from the jobs that ran the flat stage; "hrl": from those that ran the hierarchy
    get: Callable[[Row], float | None]


def _get(stage: str, key: str) -> Callable[[Row], float | None]:
    return lambda r: (getattr(r, stage) or {}).get(key)


METRICS = (
    Metric("flat CPU s", "cpu", "flat", _get("flat", "cpu_s")),
    Metric("abstract CPU s", "cpu", "hrl", _get("hrl", "cpu_s")),
    Metric("lap controller CPU s", "cpu", "hrl", lambda r: controller_cpu(r.hrl)),
    Metric("option model CPU s", "cpu", "hrl", lambda r: model_cpu(r.hrl)),
    Metric("flat peak MiB", "memory", "flat", _get("flat", "peak_rss_mib")),
    Metric("HRL peak MiB", "memory", "hrl", _get("hrl", "peak_rss_mib")),
)


def _stage_rows(rows: list[Row], stage: str) -> list[Row]:
    """The jobs that ran ``stage`` themselves (a borrowed flat baseline counts once, in its own job)."""
    return [r for r in rows if r.flat_from == "own"] if stage == "flat" else rows_with_hrl(rows)


def scaling_series(rows: list[Row]) -> list[dict]:
    """Per metric: ``label``, ``panel``, ``points`` (``(tiles, value)`` per job that has it) and ``fit``
    (``loglog_fit``, or None); metrics no job gave are left out."""
    out = []
    for m in METRICS:
        points = [(r.n_tiles, m.get(r)) for r in _stage_rows(rows, m.stage)]
        points = [(x, y) for x, y in points if y is not None]
        if points:
            out.append({"label": m.label, "panel": m.panel, "points": points, "fit": loglog_fit(points)})
    return out


def _slope_text(fit: Fit | None) -> str:
    return "-" if fit is None else f"{fit.slope:.2f}"


def scaling_report(rows: list[Row]) -> list[Table]:
    """Per (tiles, lap or course): every metric (mean ± sd over the track seeds), regret, speed-up and speed-up end
    to end; then the fitted log-log slopes."""
    size_rows = []
    groups = group_rows([r for r in rows if r.flat_from == "own" or r.hrl is not None],
                        lambda r: (r.n_tiles, not r.closed))
    for (n_tiles, course), group in sorted(groups.items()):
        seeds = sorted({(r.job.config.get("track") or {}).get("seed") for r in group} - {None})
        cells = [plain(n_tiles), plain("course" if course else "lap"), plain(compact(seeds) or None)]
        for m in METRICS:
            mine = _stage_rows(group, m.stage)
            kind = "seconds" if m.panel == "cpu" else "mebibytes"
            cells.append(stat_cell(stat([m.get(r) for r in mine]), kind, NOT_RUN if not mine else "-"))
        hrl = rows_with_hrl(group)
        cells += [stat_cell(stat([r.regret for r in hrl]), "percent"), stat_cell(stat([r.speedup for r in hrl]), "times"),
                  stat_cell(stat([r.speedup_end_to_end for r in hrl]), "times")]
        size_rows.append(cells)
    headers = ["tiles", "kind", "track seeds", *(m.label for m in METRICS), "regret", "speed-up", "speed-up end to end"]
    note = ("Per track size and kind, the mean ± sd (min-max) over the track seeds. CPU s: the process's CPU time of "
            "the stage (flat: value iteration on the whole track; abstract: the DP on the stored option model; lap "
            "controller: the greedy HRL lap with its look-ahead; option model: reading, or building, the outcome "
            "tables of the track's tile contexts). Peak MiB: the peak resident memory of the process during the "
            "stage (flat: learning and the lap; HRL: library, option model, DP and lap), process baseline included. "
            "Speed-up: flat CPU s / abstract CPU s. " + END_TO_END_NOTE + "`not run`: no job of that size ran the stage. "
            + borrowed_note(rows))
    fits = []
    for s in scaling_series(rows):
        fit = s["fit"]
        tiles = sorted({x for x, _ in s["points"]})
        fits.append([plain(s["label"]), plain(len(s["points"])), plain(f"{tiles[0]}-{tiles[-1]}"),
                     Cell(_slope_text(fit), ("" if fit is None else round(fit.slope, 3),)),
                     Cell("-" if fit is None else f"{fit.at(100):.3g}", ("" if fit is None else fit.at(100),))])
    fit_note = ("Least squares of log(value) on log(tiles) over every job (laps and courses together): value ~ "
                "tiles^slope, so 1 is linear growth and 0 none; `at 100 tiles`: the fitted value there.")
    return [Table("Scaling with the track's length", headers, size_rows, "scaling.csv", note),
            Table("Log-log slopes", ["quantity", "jobs", "tiles", "slope", "at 100 tiles"], fits,
                  "scaling_fits.csv", fit_note)]
