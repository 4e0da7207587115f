"""Figures: the track decomposed into regions (the paper's Figure 1), greedy laps over it (Figure 2), the HRL lap's
options per tile (predicted against realised steps), and the sweeps' figures (with error bars over seeds).

Figures are plain ``matplotlib.figure.Figure`` objects drawn on the Agg canvas: no pyplot state, no display, safe
in Hydra's joblib workers. Every axis over the track has an equal aspect, so a metre is a metre both ways.

Glossary:
    outline := the closed polygon of a tile in world coordinates, ``(P, 2)`` metres.
    entry edge := the segment across the track at a tile's entry pose (a region boundary, red in Figure 1).
    finish line := the exit edge of the last tile.
"""

from __future__ import annotations

import math
from pathlib import Path

from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import NullFormatter

from ta_torch.track import HALF_WIDTH, TURN_CENTRE_Y, TURN_R_IN, TURN_R_OUT, Pose, Track

LAP_COLOURS = {"flat": "tab:orange", "hrl": "tab:blue"}  # the paper's Figure 2: baseline orange, HRL blue
REGION_EDGE = "tab:red"
FINISH = "gold"
START = "purple"
ARC_POINTS = 24  # points per quarter circle of a turn's outline


def _to_world(pose: Pose, points: list[tuple[float, float]]) -> list[tuple[float, float]]:
    c, s = math.cos(pose.heading), math.sin(pose.heading)
    return [(pose.x + c * lx - s * ly, pose.y + s * lx + c * ly) for lx, ly in points]


def _local_outline(kind: str) -> list[tuple[float, float]]:
    """A tile's outline in its entry frame (metres), counter-clockwise for S and L."""
    if kind == "S":
        return [(0.0, -HALF_WIDTH), (1.0, -HALF_WIDTH), (1.0, HALF_WIDTH), (0.0, HALF_WIDTH)]
    # quarter annulus around (0, 1.5): angle -90 deg (entry edge) to 0 deg (exit edge)
    angles = [-math.pi / 2 + (math.pi / 2) * i / ARC_POINTS for i in range(ARC_POINTS + 1)]
    outer = [(TURN_R_OUT * math.cos(a), TURN_CENTRE_Y + TURN_R_OUT * math.sin(a)) for a in angles]
    inner = [(TURN_R_IN * math.cos(a), TURN_CENTRE_Y + TURN_R_IN * math.sin(a)) for a in reversed(angles)]
    points = outer + inner
    if kind == "R":  # mirror image of L in the x axis
        points = [(x, -y) for x, y in reversed(points)]
    return points


def tile_outline(kind: str, pose: Pose) -> list[tuple[float, float]]:
    """The outline of a tile of type ``kind`` (``S``, ``L`` or ``R``) entered at ``pose``, world metres."""
    return _to_world(pose, _local_outline(kind))


def _tile_centre(kind: str, pose: Pose) -> tuple[float, float]:
    if kind == "S":
        local = (0.5, 0.0)
    else:  # the middle of the centre arc (radius 1.5, angle -45 deg)
        r = (TURN_R_IN + TURN_R_OUT) / 2
        local = (r * math.cos(-math.pi / 4), TURN_CENTRE_Y + r * math.sin(-math.pi / 4))
        if kind == "R":
            local = (local[0], -local[1])
    return _to_world(pose, [local])[0]


def _edge(pose: Pose) -> tuple[list[float], list[float]]:
    """The segment across the track at ``pose`` (a tile's entry edge, or the finish line)."""
    (x0, y0), (x1, y1) = _to_world(pose, [(0.0, -HALF_WIDTH), (0.0, HALF_WIDTH)])
    return [x0, x1], [y0, y1]


def _draw_tiles(track: Track, ax: Axes, fill: str, edge: str, alpha: float = 1.0) -> None:
    for kind, pose in zip(track.tiles, track.entries, strict=True):
        xy = tile_outline(kind, pose)
        ax.fill([p[0] for p in xy], [p[1] for p in xy], facecolor=fill, edgecolor=edge, linewidth=0.8, alpha=alpha)


def _finish_line(track: Track, ax: Axes) -> None:
    xs, ys = _edge(track.finish)
    ax.plot(xs, ys, color=FINISH, linewidth=4, solid_capstyle="butt", label="finish line", zorder=3)


def _start_dot(track: Track, ax: Axes) -> None:
    x, y, _, _ = track.start_state()
    ax.plot([x], [y], "o", color=START, markersize=6, label="start", zorder=4)


def _frame(ax: Axes, title: str) -> None:
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    ax.grid(True, linewidth=0.3, alpha=0.5)


def plot_regions(track: Track, ax: Axes) -> Axes:
    """The track decomposed into regions (Figure 1): tile outlines, region boundaries, indices, start, finish.

    Args:
        track: the track to draw.
        ax: the axes to draw on (world metres, equal aspect).
    """
    _draw_tiles(track, ax, fill="0.92", edge="0.25")
    for pose in track.entries[1:]:  # region boundaries between consecutive tiles
        xs, ys = _edge(pose)
        ax.plot(xs, ys, color=REGION_EDGE, linewidth=1.5, zorder=2)
    size = 8 if track.n_tiles <= 20 else 6
    for k, (kind, pose) in enumerate(zip(track.tiles, track.entries, strict=True)):
        x, y = _tile_centre(kind, pose)
        ax.text(x, y, f"{k}{kind}", ha="center", va="center", fontsize=size, color="0.2", zorder=3)
    _finish_line(track, ax)
    _start_dot(track, ax)
    ax.plot([], [], color=REGION_EDGE, linewidth=1.5, label="region boundary")
    ax.legend(loc="best", fontsize=7)
    kind = "lap" if track.closed else "course"
    _frame(ax, f"{track.name}: {track.n_tiles} regions ({kind}, {track.centre_line:.1f} m centre line)")
    return ax


def _lap_label(name: str, lap: dict) -> str:
    steps = f"{lap['steps']} steps" if lap.get("finished") else "not finished"
    return f"{name} ({steps})"


def plot_laps(track: Track, laps: dict[str, dict], ax: Axes) -> Axes:
    """Greedy laps over the track (Figure 2): flat in orange, HRL in blue, any other policy in the next colour.

    Args:
        track: the track the laps were driven on.
        laps: policy name -> trajectory JSON (SPEC section 6: ``states`` rows ``[x, y, heading, velocity, k]``).
        ax: the axes to draw on.
    """
    plot_track(track, ax)
    for name, lap in laps.items():
        xs = [s[0] for s in lap["states"]]
        ys = [s[1] for s in lap["states"]]
        colour = LAP_COLOURS.get(name)
        ax.plot(xs, ys, "-", color=colour, linewidth=1.4, marker=".", markersize=2.5, label=_lap_label(name, lap),
                zorder=5)
        if not lap.get("finished") and xs:
            ax.plot([xs[-1]], [ys[-1]], "x", color=colour, markersize=8, zorder=6)
    ax.legend(loc="best", fontsize=7)
    _frame(ax, f"{track.name}: greedy laps")
    return ax


def plot_track(track: Track, ax: Axes) -> Axes:
    """The track alone, as the laps figure draws it under the laps: tiles, the finish line and the start."""
    _draw_tiles(track, ax, fill="0.95", edge="0.6")
    _finish_line(track, ax)
    _start_dot(track, ax)
    return ax


def track_figure(track: Track, width: float = 9.0, dpi: int = 110) -> Figure:
    """An empty figure (Agg canvas) shaped to the track's extent: ``width`` inches wide, 3.5 to 12 inches tall."""
    xs, ys = [], []
    for kind, pose in zip(track.tiles, track.entries, strict=True):
        for x, y in tile_outline(kind, pose):
            xs.append(x)
            ys.append(y)
    span_x, span_y = max(xs) - min(xs), max(ys) - min(ys)
    height = min(max(width * span_y / span_x + 1.0, 3.5 * width / 9.0), 12.0 * width / 9.0)
    fig = Figure(figsize=(width, height), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def steps_per_tile(lap: dict, n_tiles: int) -> list[int]:
    """Steps a trajectory (SPEC section 6) spent in each tile: the actions taken from a state in that tile."""
    counts = [0] * n_tiles
    for state in lap["states"][:-1]:
        counts[int(state[4])] += 1
    return counts


def options_figure(track: Track, decisions: dict, laps: dict[str, dict] | None = None) -> Figure:
    """The HRL lap's options per tile: each chosen option's predicted steps (its true cost ``V_g(f_k(s))`` where it
    was chosen) against the steps it then took, cut-offs marked; below, the realised minus the predicted steps of
    each tile and, with a flat lap, the HRL lap's steps in each tile minus the flat lap's.

    Args:
        track: the run's track.
        decisions: ``results.json``'s ``hrl.decisions`` (``policy.Decisions.to_json``); only car 0's are drawn.
        laps: policy name -> trajectory JSON, for the flat lap's steps per tile (optional).
    """
    rows = [dict(zip(decisions, values, strict=True)) for values in zip(*decisions.values(), strict=True)]
    rows = [r for r in rows if r["car"] == 0]
    fig = Figure(figsize=(max(8.0, 0.18 * track.n_tiles + 4), 6.5), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    top, bottom = fig.subplots(2, 1, sharex=True)
    order_in_tile: dict[int, int] = {}
    xs = []
    for r in rows:  # a re-decision after a cut-off sits a little right of its tile's first decision
        n = order_in_tile.get(r["tile"], 0)
        order_in_tile[r["tile"]] = n + 1
        xs.append(r["tile"] + 0.3 * n)
    realised = [r["steps"] for r in rows]
    # predictions far above every realised option (capped or unreachable values) would flatten the rest: they are
    # drawn at the top edge, labelled with their value
    ceiling = max([10.0, *(2.0 * v for v in realised)])
    top.bar(xs, realised, width=0.28, color=LAP_COLOURS["hrl"], alpha=0.45, label="realised steps")
    top.plot(xs, [min(r["predicted_steps"], ceiling) for r in rows], "o", color="black", markersize=4,
             fillstyle="none", label="predicted: V_g(f_k(s)) when chosen")
    for x, r in zip(xs, rows, strict=True):
        if r["predicted_steps"] > ceiling:
            top.annotate(f"{r['predicted_steps']:.0f}", (x, ceiling), textcoords="offset points", xytext=(0, -10),
                         ha="center", fontsize=6)
    top.set_ylim(0, ceiling * 1.05)
    cut = [(x, r["steps"]) for x, r in zip(xs, rows, strict=True) if r["cut_off"]]
    if cut:
        top.plot([c[0] for c in cut], [c[1] for c in cut], "x", color="tab:red", markersize=8, label="cut off")
    top.set_ylabel("steps of the option")
    lap = "finished" if (laps or {}).get("hrl", {}).get("finished", True) else "not finished"
    top.set_title(f"{track.name}: the HRL lap's options, predicted against realised steps ({len(rows)} decisions, "
                  f"lap {lap})")
    top.legend(fontsize=7, loc="upper right")
    per_tile = [0.0] * track.n_tiles
    for r in rows:
        per_tile[r["tile"]] += r["steps"] - r["predicted_steps"]
    floor = -ceiling
    bottom.bar(range(track.n_tiles), [max(v, floor) for v in per_tile], width=0.6, color="0.5",
               label=f"realised - predicted, per tile (clipped at {floor:.0f})")
    if laps and "flat" in laps and "hrl" in laps:
        flat, hrl = steps_per_tile(laps["flat"], track.n_tiles), steps_per_tile(laps["hrl"], track.n_tiles)
        bottom.plot(range(track.n_tiles), [h - f for h, f in zip(hrl, flat, strict=True)], ".-",
                    color=LAP_COLOURS["flat"], label="HRL - flat lap steps, per tile")
    bottom.axhline(0, color="black", linewidth=0.6)
    bottom.set_xlabel("tile")
    bottom.set_ylabel("extra steps")
    bottom.legend(fontsize=7, loc="upper right")
    ticks = range(0, track.n_tiles, max(1, track.n_tiles // 27))
    bottom.set_xticks(list(ticks), [f"{k}{track.tiles[k]}" for k in ticks], fontsize=7)
    for ax in (top, bottom):
        ax.grid(True, linewidth=0.3, alpha=0.5)
    return fig


class CarView:
    """One car on the track, redrawn in place: the track is drawn once, each ``frame`` moves the car and its trail.

    ``frame(trail, step)`` takes the states so far (``[[x, y, heading, velocity, k], ...]``, SPEC section 6 rows)
    and returns an ``(H, W, 3)`` uint8 RGB image (the Gymnasium ``rgb_array`` render mode).
    """

    def __init__(self, track: Track, width: float = 6.0, dpi: int = 80):
        self.track = track
        self.figure = track_figure(track, width, dpi)
        self.ax = self.figure.add_subplot()
        plot_track(track, self.ax)
        _frame(self.ax, track.name)
        (self.trail,) = self.ax.plot([], [], "-", color=LAP_COLOURS["hrl"], linewidth=1.0, zorder=5)
        (self.car,) = self.ax.plot([], [], linestyle="none", color="tab:red", markersize=9, zorder=6)

    def frame(self, trail: list, step: int):
        import numpy as np

        x, y, heading, velocity, k = trail[-1]
        self.trail.set_data([s[0] for s in trail], [s[1] for s in trail])
        self.car.set_data([x], [y])
        self.car.set_marker((3, 0, math.degrees(heading) - 90.0))  # a triangle pointing along the heading
        self.ax.set_title(f"{self.track.name}: step {step}, tile {int(k)}, v {velocity:.1f} m/step")
        self.figure.canvas.draw()
        return np.asarray(self.figure.canvas.buffer_rgba())[..., :3].copy()


def save_figures(track: Track, trajectories: dict[str, dict], out_dir: Path | str,
                 decisions: dict | None = None) -> dict[str, Figure]:
    """Write ``figures/regions.png``, ``figures/laps.png`` and, given the HRL lap's decisions, ``figures/options.png``
    under ``out_dir``.

    Args:
        track: the run's track.
        trajectories: policy name -> trajectory JSON (may be empty: the laps figure then shows the track only).
        out_dir: the run's output directory.
        decisions: ``hrl.decisions`` of results.json (``options_figure``), or None.

    Returns:
        ``{"regions": Figure, "laps": Figure}`` and ``"options"`` with decisions, for TensorBoard.
    """
    folder = Path(out_dir) / "figures"
    folder.mkdir(parents=True, exist_ok=True)
    figures = {"regions": track_figure(track), "laps": track_figure(track)}
    plot_regions(track, figures["regions"].add_subplot())
    plot_laps(track, trajectories, figures["laps"].add_subplot())
    if decisions is not None:
        figures["options"] = options_figure(track, decisions, trajectories)
    for name, fig in figures.items():
        fig.savefig(folder / f"{name}.png")
    return figures


METHOD_COLOURS = {"dp": "tab:blue", "dp_simulated": "tab:green", "qlearning": "tab:purple"}


def _method_colour(method: str, k: int) -> str:
    return METHOD_COLOURS.get(method, f"C{3 + k}")


def coarseness_figure(rows: list[dict], path: Path | str) -> Figure:
    """The coarseness sweep: HRL lap steps, learning time and size on disk against the number of goal sets, saved as
    PNG: one line per abstract learner and hierarchy (flat goal grids solid, airports hierarchies dashed); error bars
    of one sd where a row has several seeds.

    Args:
        rows: one dict per partition (and learner) with ``goal_sets``, ``hrl_steps`` (None: not finished),
            ``flat_steps`` (None: off or not finished), ``library_cpu_s`` and ``abstract_cpu_s``; optional:
            ``partition`` (labels each point), ``method`` (one line per method), ``hierarchy`` (``"flat"`` or
            ``"airports"``), ``library_bytes`` and ``model_bytes``, and ``<key>_sd`` for ``hrl_steps``,
            ``library_cpu_s`` and ``abstract_cpu_s`` (error bars).
        path: the PNG to write.
    """
    rows = sorted((r for r in rows if r.get("goal_sets")), key=lambda r: r["goal_sets"])
    fig = Figure(figsize=(14, 4), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    ax_steps, ax_time, ax_size = fig.subplots(1, 3)
    methods = list(dict.fromkeys(r.get("method", "dp") for r in rows))
    styles = {"flat": ("o-", ""), "airports": ("s--", " (airports)")}
    series = [(method, hierarchy, [r for r in rows if r.get("method", "dp") == method
                                   and r.get("hierarchy", "flat") == hierarchy])
              for method in methods for hierarchy in styles]
    series = [s for s in series if s[2]]
    for method, hierarchy, mine in series:
        fmt, suffix = styles[hierarchy]
        k = methods.index(method)
        done = [r for r in mine if r["hrl_steps"] is not None]
        label = ("HRL lap" if len(methods) == 1 else f"HRL lap ({method})") + suffix
        colour = LAP_COLOURS["hrl"] if len(methods) == 1 else _method_colour(method, k)
        if done:
            ax_steps.errorbar([r["goal_sets"] for r in done], [r["hrl_steps"] for r in done],
                              yerr=[r.get("hrl_steps_sd") or 0.0 for r in done], fmt=fmt, color=colour, capsize=3,
                              label=label)
        for r in done:
            if "partition" in r:
                ax_steps.annotate(r["partition"].split("-")[0] + ("*" if suffix else ""),
                                  (r["goal_sets"], r["hrl_steps"]), textcoords="offset points", xytext=(4, 4),
                                  fontsize=7)
    failed = [r for r in rows if r["hrl_steps"] is None]
    for r in failed:
        ax_steps.axvline(r["goal_sets"], color="tab:red", linestyle=":", linewidth=1)
    if failed:
        ax_steps.plot([], [], color="tab:red", linestyle=":", label="HRL not finished")
    flat = [r["flat_steps"] for r in rows if r.get("flat_steps") is not None]
    if flat:
        ax_steps.axhline(min(flat), color=LAP_COLOURS["flat"], linestyle="--", label="flat baseline")
    ax_steps.set_xscale("log")
    ax_steps.set_xlabel("goal sets per region")
    ax_steps.set_ylabel("lap steps")
    ax_steps.set_title("lap length" + (" (error bars: 1 sd over seeds)" if any(r.get("hrl_steps_sd") for r in rows)
                                       else ""))
    ax_steps.legend(fontsize=8)
    for method, hierarchy, mine in series:
        fmt, suffix = styles[hierarchy]
        tag = (f" ({method})" if len(methods) > 1 else "") + suffix
        for key, label, colour in (("library_cpu_s", "option library", "tab:green"),
                                   ("abstract_cpu_s", "abstract MDP", LAP_COLOURS["hrl"])):
            pts = [r for r in mine if r.get(key) is not None and r[key] > 0]
            if pts:
                ax_time.errorbar([r["goal_sets"] for r in pts], [r[key] for r in pts],
                                 yerr=[r.get(f"{key}_sd") or 0.0 for r in pts], fmt=fmt, color=colour, capsize=3,
                                 label=label + tag)
        for key, label, colour in (("library_bytes", "option library", "tab:green"),
                                   ("model_bytes", "option model", "tab:purple")):
            pts = [(r["goal_sets"], r[key] / 1e6) for r in mine if r.get(key)]
            if pts:
                ax_size.plot([p[0] for p in pts], [p[1] for p in pts], fmt, color=colour, label=label + tag)
    ax_time.set_yscale("log")
    ax_time.set_ylabel("CPU s")
    ax_time.set_title("learning time")
    ax_size.set_ylabel("MB on disk")
    ax_size.set_title("size on disk")
    ticks = sorted({r["goal_sets"] for r in rows})
    for ax in (ax_steps, ax_time, ax_size):
        ax.set_xscale("log")
        ax.set_xlabel("goal sets per region")
        ax.set_xticks(ticks, [str(g) for g in ticks])
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.grid(True, linewidth=0.3, alpha=0.5)
        if ax is not ax_steps and ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    return _write(fig, path)


def _write(fig: Figure, path: Path | str) -> Figure:
    """Save ``fig`` as ``path`` (its folder made if needed) and return it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return fig


def _log_scale_if_any(ax, rows: list[dict]) -> None:
    """A log speed-up axis, unless no row has a speed-up (a sweep without a flat baseline): a log axis over no
    positive value raises when the figure is saved."""
    if any(_mean_sd(r["speedup"])[0] for r in rows):
        ax.set_yscale("log")


def _mean_sd(s) -> tuple[float | None, float]:
    """A ``report.Stat``'s mean and sd (0 when it has under two values)."""
    return s.mean, s.sd or 0.0


def learners_figure(groups: list[dict], path: Path | str, labels: dict[str, str] | None = None) -> Figure:
    """Regret and speed-up per track, one bar per abstract learner, error bars of one sd over seeds.

    Args:
        groups: one dict per (track, learner): ``track``, ``method``, and ``regret``, ``speedup`` as
            ``report.Stat`` (``mean``, ``sd``; a mean of None, e.g. no lap finished, draws no bar).
        path: the PNG to write.
        labels: method -> label for the legend.
    """
    labels = labels or {}
    tracks = list(dict.fromkeys(g["track"] for g in groups))
    methods = list(dict.fromkeys(g["method"] for g in groups))
    fig = Figure(figsize=(max(8.0, 1.6 * len(tracks) + 3), 4.2), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    ax_regret, ax_speed = fig.subplots(1, 2)
    width = 0.8 / max(1, len(methods))
    for k, method in enumerate(methods):
        colour = _method_colour(method, k)
        for ax, key, scale in ((ax_regret, "regret", 100.0), (ax_speed, "speedup", 1.0)):
            xs, ys, es = [], [], []
            for g in groups:
                mean, sd = _mean_sd(g[key])
                if g["method"] == method and mean is not None:
                    xs.append(tracks.index(g["track"]) + (k - (len(methods) - 1) / 2) * width)
                    ys.append(mean * scale)
                    es.append(sd * scale)
            ax.bar(xs, ys, width=width, yerr=es, capsize=3, color=colour, label=labels.get(method, method))
    short = [t if len(t) <= 12 else f"{t[:10]}.." for t in tracks]
    for ax, label in ((ax_regret, "regret (%)"), (ax_speed, "speed-up (flat CPU / abstract CPU)")):
        ax.set_xticks(range(len(tracks)), short, fontsize=8, rotation=0 if len(tracks) <= 6 else 45)
        ax.set_ylabel(label)
        ax.grid(True, axis="y", linewidth=0.3, alpha=0.5)
    _log_scale_if_any(ax_speed, groups)
    ax_regret.set_title("regret against the flat baseline")
    ax_speed.set_title("speed-up")
    ax_regret.legend(fontsize=7)
    fig.suptitle("mean over seeds; error bars: 1 sd", fontsize=8)
    return _write(fig, path)


def transfer_random_figure(tracks: list[dict], path: Path | str, labels: dict[str, str] | None = None) -> Figure:
    """The random-track benchmark: regret and speed-up against the number of tiles, one series per abstract learner,
    error bars of one sd over seeds; laps that did not finish (on some seed) are marked.

    Args:
        tracks: one dict per (track, learner): ``n_tiles``, ``method``, ``finished`` (every seed), and ``regret``,
            ``speedup`` as ``report.Stat``.
        path: the PNG to write.
        labels: method -> label for the legend.
    """
    labels = labels or {}
    fig = Figure(figsize=(11, 4.2), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    ax_regret, ax_speed = fig.subplots(1, 2)
    methods = list(dict.fromkeys(t["method"] for t in tracks))
    any_bad = False
    for k, method in enumerate(methods):
        colour = _method_colour(method, k)
        mine = [t for t in tracks if t["method"] == method]
        for ax, key, scale in ((ax_regret, "regret", 100.0), (ax_speed, "speedup", 1.0)):
            pts = [(t["n_tiles"] + 0.6 * (k - (len(methods) - 1) / 2), *_mean_sd(t[key]), t["finished"])
                   for t in mine if t[key].mean is not None]
            ax.errorbar([p[0] for p in pts], [p[1] * scale for p in pts], yerr=[p[2] * scale for p in pts], fmt="o",
                        color=colour, capsize=3, label=labels.get(method, method), markersize=4)
            bad = [p for p in pts if not p[3]]
            if bad:
                any_bad = True
                ax.plot([p[0] for p in bad], [p[1] * scale for p in bad], "x", color="tab:red", markersize=8)
    if any_bad:
        ax_regret.plot([], [], "x", color="tab:red", label="a seed's lap not finished")
    _log_scale_if_any(ax_speed, tracks)
    ax_regret.set_ylabel("regret (%)")
    ax_speed.set_ylabel("speed-up (flat CPU / abstract CPU)")
    for ax in (ax_regret, ax_speed):
        ax.set_xlabel("tiles")
        ax.grid(True, linewidth=0.3, alpha=0.5)
    ax_regret.legend(fontsize=7)
    fig.suptitle("random tracks: mean over seeds per track; error bars: 1 sd", fontsize=8)
    return _write(fig, path)


def scaling_figure(series: list[dict], path: Path | str) -> Figure:
    """CPU time and peak memory against the track's tiles on log-log axes: each job a point, each quantity's
    least-squares line on log-log axes drawn over its tiles, its slope in the legend.

    Args:
        series: one dict per quantity: ``label``, ``panel`` (``"cpu"``: seconds, left; ``"memory"``: MiB, right),
            ``points`` (``(tiles, value)`` pairs, values > 0) and ``fit`` (an object with ``slope`` and ``at(x)``,
            e.g. ``report.scaling.Fit``, or None: points only).
        path: the PNG to write.
    """
    fig = Figure(figsize=(11, 4.4), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    axes = dict(zip(("cpu", "memory"), fig.subplots(1, 2), strict=True))
    markers = "osD^v<>"
    for k, s in enumerate(series):
        ax = axes[s["panel"]]
        colour = f"C{k % 10}"
        xs, ys = [p[0] for p in s["points"]], [p[1] for p in s["points"]]
        fit = s["fit"]
        label = s["label"] + ("" if fit is None else f" (slope {fit.slope:.2f})")
        ax.plot(xs, ys, markers[k % len(markers)], color=colour, markersize=4, alpha=0.75, label=label)
        if fit is not None:
            lo, hi = min(xs), max(xs)
            grid = [lo * (hi / lo) ** (i / 20) for i in range(21)]
            ax.plot(grid, [fit.at(x) for x in grid], "-", color=colour, linewidth=1)
    tiles = sorted({p[0] for s in series for p in s["points"]})
    for key, ax in axes.items():
        ax.set_xscale("log")
        ax.set_xticks(tiles, [str(t) for t in tiles])  # the sizes run, in plain numbers
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("tiles")
        ax.grid(True, which="both", linewidth=0.3, alpha=0.5)
        if ax.get_legend_handles_labels()[0]:
            ax.set_yscale("log")
            ax.legend(fontsize=7)
        ax.set_ylabel("CPU s" if key == "cpu" else "peak resident memory (MiB)")
    axes["cpu"].set_title("CPU time per stage")
    axes["memory"].set_title("peak memory per stage")
    fig.suptitle("one point per job; lines: least squares on log-log axes", fontsize=8)
    return _write(fig, path)
