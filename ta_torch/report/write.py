"""``write_report``: a sweep's report of one kind (Markdown), its CSVs, ``jobs.csv`` and its figure."""

from __future__ import annotations

from pathlib import Path

from ta_torch.report.jobs import (
    KINDS,
    METHODS,
    Baselines,
    Row,
    baseline_jobs,
    detect_kind,
    jobs_without_results,
    load_jobs,
    make_rows,
)
from ta_torch.report.kinds import (
    coarseness_report,
    coarseness_rows,
    paper_method_report,
    random_track_rows,
    tables_report,
    transfer_random_report,
    transfer_report,
)
from ta_torch.report.peers import peers_report
from ta_torch.report.scaling import scaling_report, scaling_series
from ta_torch.report.stats import by_track_and_method, rows_with_hrl, stat
from ta_torch.report.tables import compact, jobs_table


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
    rows = make_rows(jobs, Baselines(jobs, baseline_jobs(list(baseline))))
    tables = {"tables": tables_report, "coarseness": coarseness_report, "transfer": transfer_report,
              "transfer_random": transfer_random_report, "paper_method": paper_method_report,
              "peers": peers_report, "scaling": scaling_report}[kind](rows)
    seeds = sorted({r.seed for r in rows if r.seed is not None})
    parts = [f"# {kind} report: {sweep_dir}", "",
             f"{len(jobs)} jobs with results" + (f", seeds {compact(seeds)}." if seeds else ".")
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
    # matplotlib only when a report is written
    from ta_torch.plots import coarseness_figure, learners_figure, scaling_figure, transfer_random_figure

    if kind == "peers":  # one table, no figure
        return ""
    if kind == "scaling":
        series = scaling_series(rows)
        if not series:
            return ""
        scaling_figure(series, sweep_dir / "scaling.png")
        return "![scaling](scaling.png)\n"
    if kind == "coarseness":
        coarseness_figure(coarseness_rows(rows), sweep_dir / "coarseness.png")
        return "![coarseness](coarseness.png)\n"
    if kind == "transfer_random":
        if not rows_with_hrl(rows):
            return ""
        transfer_random_figure(list(random_track_rows(rows).values()), sweep_dir / "transfer_random.png",
                               labels=METHODS)
        return "![transfer_random](transfer_random.png)\n"
    groups = [{"track": track, "method": method, "regret": stat([r.regret for r in group]),
               "speedup": stat([r.speedup for r in group])}
              for (track, method), group in by_track_and_method(rows_with_hrl(rows)).items()]
    if not groups:
        return ""
    learners_figure(groups, sweep_dir / "learners.png", labels=METHODS)
    return "![learners](learners.png)\n"
