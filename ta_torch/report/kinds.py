"""The report kinds of the HRL stage: the paper's Tables 1-2 and the learners side by side (``tables``), the coarseness
study, transfer, the random-track benchmark (``transfer_random``) and the paper's own pipeline (``paper_method``)."""

from __future__ import annotations

import math
import re
import statistics
from collections.abc import Callable

from ta_torch.report.jobs import (
    HRL_METHODS,
    LONG_TRACK_TILES,
    NONE,
    NOT_RUN,
    OFF,
    PAPER_BASELINE,
    PAPER_HRL,
    TRACK_NAMES,
    Row,
    controller_cpu,
    library_of,
    method_label,
    model_cpu,
)
from ta_torch.report.stats import by_track_and_method, group_rows, method_order, percentile, rows_with_hrl, stat
from ta_torch.report.tables import (
    END_TO_END_NOTE,
    FORMATS,
    Cell,
    Table,
    borrowed_note,
    finished_cell,
    group_stat,
    missing_methods_note,
    plain,
    runs_cell,
    stat_cell,
    steps_cell,
)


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


def _megabytes(value: float | None) -> float | None:
    return None if value is None else value / 1e6


# ---- the report kinds ----

def flat_table(rows: list[Row]) -> Table:
    """Table 1: the flat baseline per track and flat learner, from the jobs that ran it."""
    own = [r for r in rows if r.flat_from == "own"]
    out = []
    for (track, learner), group in group_rows(own, lambda r: (r.track, r.job.flat_learner)).items():
        paper = PAPER_BASELINE.get(track) if group[0].job.tiles in TRACK_NAMES else None
        flats = [r.flat for r in group]
        out.append([plain(track), plain(learner), runs_cell(group), finished_cell(flats), steps_cell(flats),
                    group_stat(group, lambda r: r.flat["cpu_s"], "seconds"),
                    group_stat(group, lambda r: r.flat.get("wall_s"), "seconds"),
                    plain(paper[0] if paper else None), stat_cell(stat([paper[1] if paper else None]), "seconds")])
    return Table("Table 1: flat baseline",
                 ["track", "flat learner", "runs", "finished", "steps", "CPU s", "wall s", "paper steps", "paper CPU s"],
                 out, "table1_baseline.csv", "" if out else "No job ran the flat stage.")


def hrl_table(rows: list[Row]) -> Table:
    """Table 2: the HRL lap per track and abstract learner, the paper's numbers beside."""
    out = []
    for (track, method), group in by_track_and_method(rows_with_hrl(rows)).items():
        paper = PAPER_HRL.get(track) if group[0].job.tiles in TRACK_NAMES else None
        hrls = [r.hrl for r in group]
        loaded = sorted({str(library_of(r.hrl).get("loaded")) for r in group})
        out.append([
            plain(track), plain(method_label(method)), runs_cell(group), finished_cell(hrls), steps_cell(hrls),
            group_stat(group, lambda r: r.hrl["cpu_s"], "seconds"),
            group_stat(group, lambda r: library_of(r.hrl).get("cpu_s"), "seconds"),
            group_stat(group, lambda r: model_cpu(r.hrl), "seconds"), plain(", ".join(loaded)),
            group_stat(group, lambda r: controller_cpu(r.hrl), "seconds"),
            group_stat(group, lambda r: r.regret, "percent"), group_stat(group, lambda r: r.speedup, "times"),
            group_stat(group, lambda r: r.speedup_end_to_end, "times"), plain(paper[0] if paper else None), stat_cell(stat([paper[1] if paper else None]), "seconds"),
            stat_cell(stat([paper[2] if paper else None]), "percent"),
            stat_cell(stat([paper[3] if paper else None]), "times"),
        ])
    note = "Speed-up: flat CPU s / abstract-stage CPU s, per learner (SPEC section 6: learning time). The HRL lap's "
    note += ("controller runs options ahead on the track at every tile entry (controller.lookahead): its CPU time "
             "is the lap CPU s column, not part of the speed-up; the speed-up end to end counts it, flat CPU s / "
             "(abstract-stage CPU s + lap CPU s). ")
    note += "The option library is learned once and reused "
    note += "by every track: its time is not in the abstract stage. "
    if any(r.method.startswith("dp") and not r.method.startswith("dp_simulated") for r in rows):
        note += ("Neither is the DP's option model (every option's outcome from every entry node of each tile "
                 "context, built once per library) in the abstract stage of `DP, stored option model`; `DP, options "
                 "simulated per run` pays for its option runs in every run. ")
    note += missing_methods_note(rows) + " " + borrowed_note(rows)
    return Table("Table 2: HRL (termination approximation)",
                 ["track", "abstract learner", "runs", "finished", "steps", "CPU s (abstract stage)", "library CPU s",
                  "option model CPU s", "library loaded", "lap CPU s (controller)", "regret", "speed-up",
                  "speed-up end to end", "paper steps", "paper CPU s", "paper regret", "paper speed-up"],
                 out, "table2_hrl.csv", note)


def learners_table(rows: list[Row]) -> Table:
    """Per track, the regret, speed-up and speed-up end to end of every abstract learner side by side (``not run``
    where a learner did not run on the track), and the flat CPU time they are measured against."""
    hrl = rows_with_hrl(rows)
    methods = [m for m in HRL_METHODS] + sorted({r.method for r in hrl} - set(HRL_METHODS))
    out = []
    for track, group in group_rows(hrl, lambda r: (r.track,)).items():
        by_method = group_rows(group, lambda r: (r.method,))
        flat_cpu = stat([r.flat["cpu_s"] if r.flat else None for r in _unique_flats(group)])
        cells = [plain(track[0]), stat_cell(flat_cpu, "seconds")]
        for m in methods:
            g = by_method.get((m,))
            cells += ([group_stat(g, lambda r: r.regret, "percent"), group_stat(g, lambda r: r.speedup, "times"),
                       group_stat(g, lambda r: r.speedup_end_to_end, "times")]
                      if g else [Cell(NOT_RUN, ("", "", "", "")) for _ in range(3)])
        out.append(cells)
    headers = ["track", "flat CPU s"]
    for m in methods:
        headers += [f"regret ({method_label(m)})", f"speed-up ({method_label(m)})",
                    f"speed-up end to end ({method_label(m)})"]
    note = ("Speed-up of each abstract learner over the same flat baseline (flat CPU s / abstract-stage CPU s). "
            + END_TO_END_NOTE + missing_methods_note(rows))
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
    for (partition, method), group in group_rows(rows_with_hrl(rows), lambda r: (r.partition, r.method)).items():
        steps = stat([r.hrl_steps for r in group])
        lib, model, abstract = (stat([get(r) for r in group]) for get in (
            lambda r: library_of(r.hrl).get("cpu_s"), lambda r: model_cpu(r.hrl), lambda r: r.hrl["cpu_s"]))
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
                                      method_order(r["method"])))


def coarseness_report(rows: list[Row]) -> list[Table]:
    table_rows = []
    for c in coarseness_rows(rows):
        group = c["group"]
        hrls = [r.hrl for r in group]
        table_rows.append([
            plain(c["partition"]), plain(c["goal_sets"]), plain(c["hierarchy"]), plain(method_label(c["method"])),
            runs_cell(group), finished_cell(hrls), steps_cell(hrls),
            group_stat(group, lambda r: library_of(r.hrl).get("cpu_s"), "seconds"),
            group_stat(group, lambda r: _megabytes(_bytes(r.hrl, "library")), "megabytes"),
            group_stat(group, lambda r: model_cpu(r.hrl), "seconds"),
            group_stat(group, lambda r: _megabytes(_bytes(r.hrl, "option_model")), "megabytes"),
            group_stat(group, lambda r: r.hrl["cpu_s"], "seconds"),
            group_stat(group, lambda r: r.regret, "percent"),
            stat_cell(stat([r.flat_steps for r in _unique_flats(group)]), "steps"),
        ])
    tracks = sorted({r.track for r in rows_with_hrl(rows)})
    note = f"Track {', '.join(tracks)}. " + (borrowed_note(rows) if any(r.flat for r in rows) else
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
    hrl = rows_with_hrl(rows)
    hrl_tracks = {r.track for r in hrl}
    shown = hrl + [r for r in rows if r.hrl is None and r.track not in hrl_tracks]  # flat-only tracks: one row
    for (track, method), group in by_track_and_method(shown).items():
        hrls = [r.hrl for r in group]
        flats = [r.flat for r in _unique_flats(group)]
        built = sorted({c for r in group for c in ((r.hrl or {}).get("option_model") or {}).get("built", [])})
        loaded = sorted({str(library_of(r.hrl).get("loaded")) for r in group if r.hrl})
        out.append([
            plain(track), plain(group[0].n_tiles), *extra(group[0]),
            plain(method_label(method) if method != "flat" else OFF), runs_cell(group),
            finished_cell(hrls) if group[0].hrl else Cell(OFF, (OFF,)),
            steps_cell(hrls), group_stat(group, lambda r: r.hrl["cpu_s"] if r.hrl else None, "seconds"),
            group_stat(group, lambda r: model_cpu(r.hrl), "seconds"),
            steps_cell(flats), stat_cell(stat([f["cpu_s"] if f else None for f in flats]), "seconds"),
            group_stat(group, lambda r: r.speedup, "times"), group_stat(group, lambda r: r.speedup_end_to_end, "times"),
            group_stat(group, lambda r: r.regret, "percent"),
            plain(", ".join(loaded) or None), plain(", ".join(built) or NONE),
        ])
    return out


def transfer_report(rows: list[Row]) -> list[Table]:
    libraries = sorted({library_of(r.hrl)["path"] for r in rows_with_hrl(rows) if library_of(r.hrl).get("path")})
    if len(libraries) == 1:
        note = f"Every job used one option library: `{libraries[0]}`."
    else:
        note = f"The jobs used {len(libraries)} option libraries: " + ", ".join(f"`{p}`" for p in libraries)
    table = Table("Transfer: one option library, many tracks",
                  ["track", "tiles", "abstract learner", "runs", "finished", "HRL steps", "abstract CPU s",
                   "option model CPU s", "flat steps", "flat CPU s", "speed-up", "speed-up end to end", "regret",
                   "library loaded", "model contexts built"],
                  _transfer_rows(rows), "transfer.csv",
                  note + " " + END_TO_END_NOTE + missing_methods_note(rows) + " " + borrowed_note(rows))
    return [table, learners_table(rows)]


def random_track_rows(rows: list[Row]) -> dict[tuple[str, str], dict]:
    """Per (track, abstract learner): the means over its seeds (regret over the seeds whose laps finished), the
    track's tiles, and whether every seed finished (the benchmark's summary and figure read these)."""
    out = {}
    for (track, method), group in by_track_and_method(rows_with_hrl(rows)).items():
        out[(track, method)] = {
            "track": track, "method": method, "n_tiles": group[0].n_tiles, "runs": len(group),
            "finished": all(r.hrl_steps is not None for r in group),
            "regret": stat([r.regret for r in group]), "abstract_cpu_s": stat([r.hrl["cpu_s"] for r in group]),
            "speedup": stat([r.speedup for r in group]),
            "speedup_end_to_end": stat([r.speedup_end_to_end for r in group]),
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
                       "option model CPU s", "flat steps", "flat CPU s", "speed-up", "speed-up end to end", "regret",
                       "library loaded", "model contexts built"],
                      _transfer_rows(rows, lambda r: [plain("lap" if r.closed else "course")]),
                      "transfer_random.csv", END_TO_END_NOTE + missing_methods_note(rows) + " " + borrowed_note(rows))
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
                *_summary_cells([t["speedup_end_to_end"].mean for t in chosen
                                 if t["speedup_end_to_end"].mean is not None], "times", with_min=True),
            ])
    note = ("Each track counts once: its value is the mean over its seeds (regret over the seeds whose laps finished); "
            "then the mean, the 90th percentile (linear interpolation) and the max over tracks, and for the speed-ups "
            "also the min. `tracks finished`: tracks on which every seed's HRL lap finished. " + END_TO_END_NOTE
            + missing_methods_note(rows))
    headers = ["abstract learner", "subset", "tracks", "tracks finished", "regret mean", "regret p90", "regret max",
               "abstract CPU s mean", "abstract CPU s p90", "abstract CPU s max",
               "speed-up mean", "speed-up p90", "speed-up max", "speed-up min", "speed-up end to end mean",
               "speed-up end to end p90", "speed-up end to end max", "speed-up end to end min"]
    return [per_track, Table("Summary over tracks", headers, summary, "transfer_random_summary.csv", note)]


def paper_method_report(rows: list[Row]) -> list[Table]:
    """Tables 1-2 and the learners, then Algorithm 1 against the paper's regret and speed-up on m1-m4."""
    out = []
    for (track, method), group in by_track_and_method(rows_with_hrl(rows)).items():
        paper = PAPER_HRL.get(track) if group[0].job.tiles in TRACK_NAMES else None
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
            runs_cell(group), finished_cell([r.hrl for r in group]), stat_cell(reg, "percent"),
            stat_cell(stat([paper[2]]), "percent"),
            verdict(reg.mean is not None and reg.mean <= paper[2] and len(reg.values) == len(group), meets_regret),
            stat_cell(spd, "times"), stat_cell(stat([paper[3]]), "times"),
            verdict(spd.mean is not None and spd.mean >= paper[3], meets_speedup),
            group_stat(group, lambda r: r.speedup_end_to_end, "times"),
        ])
    learners = sorted({r.job.flat_learner for r in rows_with_hrl(rows)})
    note = ("Algorithm 1's HRL lap against the flat baseline of the same track and seed, measured as the paper did: "
            "speed-up = flat CPU s / Algorithm 1's abstract-stage CPU s (the option library learned once before the "
            "jobs). A verdict reads the mean over runs (for regret, only when every run finished), and counts the "
            "runs that meet the paper's number on their own. The paper's speed-up leaves out the lap's controller; "
            + END_TO_END_NOTE)
    if learners != ["Q-learning"]:
        note += f" The flat learner here is {', '.join(learners) or 'unknown'}, not the paper's Q-learning."
    headers = ["track", "flat learner", "runs", "finished", "regret", "paper regret", "regret at most the paper's",
               "speed-up", "paper speed-up", "speed-up at least the paper's", "speed-up end to end"]
    table = Table("The paper's method against the paper", headers, out, "paper_method.csv", note)
    return [flat_table(rows), hrl_table(rows), table]
