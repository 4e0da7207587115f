"""Figures: the track decomposed into regions (the paper's Figure 1), greedy laps over it (Figure 2), and the
coarseness sweep's curves.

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
    _draw_tiles(track, ax, fill="0.95", edge="0.6")
    _finish_line(track, ax)
    _start_dot(track, ax)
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


def _track_figure(track: Track) -> Figure:
    xs, ys = [], []
    for kind, pose in zip(track.tiles, track.entries, strict=True):
        for x, y in tile_outline(kind, pose):
            xs.append(x)
            ys.append(y)
    span_x, span_y = max(xs) - min(xs), max(ys) - min(ys)
    width = 9.0
    height = min(max(width * span_y / span_x + 1.0, 3.5), 12.0)
    fig = Figure(figsize=(width, height), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_figures(track: Track, trajectories: dict[str, dict], out_dir: Path | str) -> dict[str, Figure]:
    """Write ``figures/regions.png`` and ``figures/laps.png`` under ``out_dir``.

    Args:
        track: the run's track.
        trajectories: policy name -> trajectory JSON (may be empty: the laps figure then shows the track only).
        out_dir: the run's output directory.

    Returns:
        ``{"regions": Figure, "laps": Figure}``, for TensorBoard.
    """
    folder = Path(out_dir) / "figures"
    folder.mkdir(parents=True, exist_ok=True)
    figures = {"regions": _track_figure(track), "laps": _track_figure(track)}
    plot_regions(track, figures["regions"].add_subplot())
    plot_laps(track, trajectories, figures["laps"].add_subplot())
    for name, fig in figures.items():
        fig.savefig(folder / f"{name}.png")
    return figures


def coarseness_figure(rows: list[dict], path: Path | str) -> Figure:
    """The coarseness sweep: HRL lap steps, learning time and size on disk against the number of goal sets, flat goal
    grids and airports hierarchies as two series, saved as PNG.

    Args:
        rows: one dict per partition with ``goal_sets``, ``hrl_steps`` (None: not finished), ``flat_steps``
            (None: off or not finished), ``library_cpu_s`` and ``abstract_cpu_s``; optional: ``partition`` (a
            label), ``hierarchy`` (``"flat"`` or ``"airports"``), ``library_bytes`` and ``model_bytes``.
        path: the PNG to write.
    """
    rows = sorted((r for r in rows if r.get("goal_sets")), key=lambda r: r["goal_sets"])
    fig = Figure(figsize=(14, 4), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    ax_steps, ax_time, ax_size = fig.subplots(1, 3)
    series = [(h, [r for r in rows if r.get("hierarchy", "flat") == h]) for h in ("flat", "airports")]
    styles = {"flat": ("o-", ""), "airports": ("s--", " (airports)")}
    for hierarchy, group in series:
        marker, suffix = styles[hierarchy]
        done = [r for r in group if r["hrl_steps"] is not None]
        if done:
            ax_steps.plot([r["goal_sets"] for r in done], [r["hrl_steps"] for r in done], marker,
                          color=LAP_COLOURS["hrl"], label="HRL lap" + suffix)
        for r in done:
            if "partition" in r:
                ax_steps.annotate(r["partition"].split("-")[0] + ("*" if suffix else ""), (r["goal_sets"], r["hrl_steps"]),
                                  textcoords="offset points", xytext=(4, 4), fontsize=7)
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
    ax_steps.set_title("lap length")
    ax_steps.legend(fontsize=8)
    for hierarchy, group in series:
        marker, suffix = styles[hierarchy]
        for key, label, colour in (("library_cpu_s", "option library", "tab:green"),
                                   ("abstract_cpu_s", "abstract MDP", LAP_COLOURS["hrl"])):
            pts = [(r["goal_sets"], r[key]) for r in group if r.get(key) is not None and r[key] > 0]
            if pts:
                ax_time.plot([p[0] for p in pts], [p[1] for p in pts], marker, color=colour, label=label + suffix)
        for key, label, colour in (("library_bytes", "option library", "tab:green"),
                                   ("model_bytes", "option model", "tab:purple")):
            pts = [(r["goal_sets"], r[key] / 1e6) for r in group if r.get(key)]
            if pts:
                ax_size.plot([p[0] for p in pts], [p[1] for p in pts], marker, color=colour, label=label + suffix)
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
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return fig
