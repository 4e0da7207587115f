"""Figures (``ta_torch.plots``): the tile outlines follow the track geometry, the figures are written as non-empty
PNGs with an equal aspect, and each figure draws what it says: its series, their data and their error bars, read
back from the returned ``Figure`` (containers, lines, LineCollections, labels); no learning here (trajectories are
drawn along the centre line)."""

from __future__ import annotations

import math

import pytest
from matplotlib.container import BarContainer, ErrorbarContainer

from ta_torch.plots import (
    coarseness_figure,
    learners_figure,
    options_figure,
    plot_laps,
    save_figures,
    steps_per_tile,
    tile_outline,
    transfer_random_figure,
)
from ta_torch.report import stat
from ta_torch.track import make_track, standard_track

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _is_png(path) -> bool:
    data = path.read_bytes()
    return data.startswith(PNG_MAGIC) and len(data) > 5_000


def _half_errors(container: ErrorbarContainer) -> list[float] | None:
    """Each point's half error bar, read off the bars' LineCollection (None: the series has no y error bars)."""
    _, _, bar_lines = container.lines
    if not container.has_yerr or not bar_lines:
        return None
    return [(seg[1][1] - seg[0][1]) / 2 for seg in bar_lines[0].get_segments()]


def _errorbar_series(ax) -> dict[str, tuple[list[float], list[float], list[float] | None]]:
    """label -> (x, y, half errors) of every labelled ``errorbar`` series on ``ax``."""
    out = {}
    for c in ax.containers:
        if isinstance(c, ErrorbarContainer) and not c.get_label().startswith("_"):
            data = c.lines[0]
            out[c.get_label()] = ([float(v) for v in data.get_xdata()], [float(v) for v in data.get_ydata()],
                                  _half_errors(c))
    return out


def _bar_series(ax) -> dict[str, tuple[list[float], list[float], list[float] | None]]:
    """label -> (bar centres, heights, half errors) of every ``bar`` set on ``ax``."""
    return {c.get_label(): ([p.get_x() + p.get_width() / 2 for p in c.patches], [p.get_height() for p in c.patches],
                            _half_errors(c.errorbar) if c.errorbar is not None else None)
            for c in ax.containers if isinstance(c, BarContainer)}


def _legend(ax) -> list[str]:
    return [t.get_text() for t in ax.get_legend().get_texts()]


def _centre_lap(track, finished: bool = True) -> dict:
    """A trajectory through the middle of each tile's entry edge (not a driven lap: enough for a figure)."""
    states = [[p.x, p.y, p.heading, 0.2, k] for k, p in enumerate(track.entries)]
    states.append([track.finish.x, track.finish.y, track.finish.heading, 0.2, track.n_tiles - 1])
    actions = [4] * (len(states) - 1)
    return {"track": track.tiles, "policy": "x", "states": states, "actions": actions, "finished": finished,
            "steps": len(actions) if finished else None}


@pytest.mark.parametrize("kind", ["S", "L", "R"])
def test_tile_outlines_match_the_tile_geometry(kind):
    track = make_track(kind)
    pts = tile_outline(kind, track.entries[0])
    xs, ys = [p[0] for p in pts], [p[1] for p in pts]
    if kind == "S":
        assert (min(xs), max(xs), min(ys), max(ys)) == pytest.approx((0, 1, -0.5, 0.5))
    else:  # a quarter annulus of radius 1..2 around (0, +-1.5), inside a 2 m x 2 m box
        cy = 1.5 if kind == "L" else -1.5
        radii = [math.hypot(x, y - cy) for x, y in pts]
        assert all(r == pytest.approx(1.0) or r == pytest.approx(2.0) for r in radii)
        assert max(xs) - min(xs) == pytest.approx(2.0) and max(ys) - min(ys) == pytest.approx(2.0)
    # the exit edge (finish line here) lies on the outline: both its ends are outline points
    f = track.finish
    ends = [(f.x - 0.5 * math.sin(f.heading), f.y + 0.5 * math.cos(f.heading)),
            (f.x + 0.5 * math.sin(f.heading), f.y - 0.5 * math.cos(f.heading))]
    for ex, ey in ends:
        assert min(math.hypot(ex - x, ey - y) for x, y in pts) < 1e-9


def test_consecutive_tiles_share_their_edges_on_m2():
    track = standard_track("m2")
    for k in range(track.n_tiles - 1):
        a = tile_outline(track.tiles[k], track.entries[k])
        b = tile_outline(track.tiles[k + 1], track.entries[k + 1])
        shared = sum(min(math.hypot(x - u, y - v) for u, v in a) < 1e-9 for x, y in b)
        assert shared >= 2, f"tiles {k} and {k + 1} do not meet"


def test_save_figures_writes_two_pngs_with_equal_aspect(tmp_path):
    track = make_track("SSLSSRSS")
    laps = {"flat": _centre_lap(track), "hrl": _centre_lap(track, finished=False)}
    figures = save_figures(track, laps, tmp_path)
    assert set(figures) == {"regions", "laps"}
    for name in ("regions", "laps"):
        assert _is_png(tmp_path / "figures" / f"{name}.png")
        ax = figures[name].axes[0]
        assert ax.get_aspect() == 1.0  # a metre is a metre both ways
    labels = [t.get_text() for t in figures["laps"].axes[0].get_legend().get_texts()]
    assert f"flat ({len(track.tiles)} steps)" in labels
    assert "hrl (not finished)" in labels  # never a number for a lap that did not finish
    tile_labels = {t.get_text() for t in figures["regions"].axes[0].texts}
    assert {f"{k}{t}" for k, t in enumerate(track.tiles)} <= tile_labels


def test_laps_are_drawn_in_the_papers_colours(tmp_path):
    from matplotlib.colors import to_rgba
    from matplotlib.figure import Figure

    track = make_track("SSLS")
    ax = Figure().add_subplot()
    plot_laps(track, {"flat": _centre_lap(track), "hrl": _centre_lap(track)}, ax)
    colours = {line.get_label(): to_rgba(line.get_color()) for line in ax.get_lines()}
    assert colours["flat (4 steps)"] == to_rgba("tab:orange")
    assert colours["hrl (4 steps)"] == to_rgba("tab:blue")


def test_figures_of_a_long_closed_track_and_an_empty_lap_set(tmp_path):
    track = standard_track("m4")
    figures = save_figures(track, {}, tmp_path)
    assert _is_png(tmp_path / "figures" / "regions.png") and _is_png(tmp_path / "figures" / "laps.png")
    regions, laps = figures["regions"].axes[0], figures["laps"].axes[0]
    assert len(regions.patches) == len(laps.patches) == track.n_tiles  # every tile's outline, on both figures
    assert [t.get_text() for t in regions.texts] == [f"{k}{kind}" for k, kind in enumerate(track.tiles)]
    boundaries = [line for line in regions.get_lines() if line.get_color() == "tab:red" and len(line.get_xdata())]
    assert len(boundaries) == track.n_tiles - 1  # between consecutive tiles (the finish line is drawn apart)
    assert _legend(regions) == ["finish line", "start", "region boundary"]
    # no lap: the track alone, its finish line and start, and no trajectory
    assert [line.get_label() for line in laps.get_lines()] == ["finish line", "start"]
    assert _legend(laps) == ["finish line", "start"]


def test_coarseness_figure_with_a_lap_not_finished(tmp_path):
    rows = [{"partition": "1x1x1", "goal_sets": 1, "hrl_steps": 30, "flat_steps": 20, "library_cpu_s": 2.0,
             "abstract_cpu_s": 0.1},
            {"partition": "3x3x2", "goal_sets": 18, "hrl_steps": None, "flat_steps": 20, "library_cpu_s": 20.0,
             "abstract_cpu_s": 0.5, "library_bytes": 2e6, "model_bytes": 5e5},
            {"partition": "5x5x4-airports-3x3x2-0.5m", "goal_sets": 100, "hierarchy": "airports", "hrl_steps": 25,
             "flat_steps": 20, "library_cpu_s": 30.0, "abstract_cpu_s": 0.9, "library_bytes": 8e7, "model_bytes": 1e7}]
    fig = coarseness_figure(rows, tmp_path / "c.png")
    assert _is_png(tmp_path / "c.png")
    ax_steps, ax_time, ax_size = fig.axes
    # lap steps: one series per hierarchy over the laps that finished; the one that did not is a red dotted line
    assert _errorbar_series(ax_steps) == {"HRL lap": ([1.0], [30.0], [0.0]),
                                          "HRL lap (airports)": ([100.0], [25.0], [0.0])}
    (not_finished,) = [line for line in ax_steps.get_lines() if line.get_linestyle() == ":" and len(line.get_xdata())]
    assert list(not_finished.get_xdata()) == [18, 18] and not_finished.get_color() == "tab:red"
    (flat,) = [line for line in ax_steps.get_lines() if line.get_label() == "flat baseline"]
    assert list(flat.get_ydata()) == [20, 20]
    assert _legend(ax_steps) == ["HRL not finished", "flat baseline", "HRL lap", "HRL lap (airports)"]
    assert [t.get_text() for t in ax_steps.texts] == ["1x1x1", "5x5x4*"]  # the points' partitions, airports starred
    # learning time: the library and the abstract MDP of every row, the one not finished included
    assert _errorbar_series(ax_time) == {
        "option library": ([1.0, 18.0], [2.0, 20.0], [0.0, 0.0]), "abstract MDP": ([1.0, 18.0], [0.1, 0.5], [0.0, 0.0]),
        "option library (airports)": ([100.0], [30.0], [0.0]), "abstract MDP (airports)": ([100.0], [0.9], [0.0])}
    # size on disk, in MB, where a row has it; airports dashed
    sizes = {line.get_label(): (list(line.get_xdata()), list(line.get_ydata()), line.get_linestyle())
             for line in ax_size.get_lines()}
    assert sizes == {"option library": ([18], [2.0], "-"), "option model": ([18], [0.5], "-"),
                     "option library (airports)": ([100], [80.0], "--"),
                     "option model (airports)": ([100], [10.0], "--")}


def _decisions(track, cut_tile: int | None = None) -> dict:
    """One decision per tile (two on ``cut_tile``: the first cut off), as ``policy.Decisions.to_json`` writes them."""
    rows = []
    step = 0
    for k in range(track.n_tiles):
        for redo in ([False, True] if k == cut_tile else [False]):
            rows.append({"car": 0, "step": step, "tile": k, "cell": 0, "option": 1, "predicted_steps": 3.5,
                         "predicted_completion": 40.0 - k, "steps": 100 if (k == cut_tile and not redo) else 4,
                         "cut_off": k == cut_tile and not redo, "redecided": redo})
            step += rows[-1]["steps"]
    rows[0]["predicted_steps"] = 1e4  # a capped prediction: drawn at the top edge, labelled
    return {key: [r[key] for r in rows] for key in rows[0]}


def test_options_figure_is_saved_beside_the_laps_and_marks_cut_offs(tmp_path):
    track = make_track("SSLSSRSS")
    laps = {"flat": _centre_lap(track), "hrl": _centre_lap(track)}
    figures = save_figures(track, laps, tmp_path, _decisions(track, cut_tile=2))
    assert set(figures) == {"regions", "laps", "options"} and _is_png(tmp_path / "figures" / "options.png")
    top, bottom = figures["options"].axes
    labels = [t.get_text() for t in top.get_legend().get_texts()]
    assert "cut off" in labels and "realised steps" in labels
    assert "10000" in [t.get_text() for t in top.texts]  # the capped prediction, named
    assert "HRL - flat lap steps, per tile" in [t.get_text() for t in bottom.get_legend().get_texts()]
    assert "cut off" not in [t.get_text() for t in options_figure(track, _decisions(track)).axes[0]
                             .get_legend().get_texts()]


def test_steps_per_tile_count_the_actions_taken_in_each_tile():
    track = make_track("SSL")
    lap = {"states": [[0, 0, 0, 0, 0], [0, 0, 0, 0, 0], [0, 0, 0, 0, 1], [0, 0, 0, 0, 2], [0, 0, 0, 0, 2]]}
    assert steps_per_tile(lap, track.n_tiles) == [2, 1, 1]


METHODS = ("dp", "dp_simulated", "qlearning")


def test_learners_figure_draws_one_bar_set_per_learner_with_error_bars(tmp_path):
    groups = [{"track": t, "method": m, "regret": stat([0.01 * (i + j), 0.01 * (i + j) + 0.02, None]),
               "speedup": stat([20.0 + 10 * i + j, 30.0 + 10 * i + j])}
              for i, t in enumerate(("m1", "m2")) for j, m in enumerate(METHODS)]
    groups.append({"track": "m3", "method": "dp", "regret": stat([None]), "speedup": stat([25.0])})  # not finished
    fig = learners_figure(groups, tmp_path / "l.png", labels={"dp": "DP"})
    assert _is_png(tmp_path / "l.png")
    ax_regret, ax_speed = fig.axes
    for ax, key, scale in ((ax_regret, "regret", 100.0), (ax_speed, "speedup", 1.0)):
        series = _bar_series(ax)
        assert list(series) == ["DP", "dp_simulated", "qlearning"]  # one bar set per learner, the labels given
        for j, (method, label) in enumerate(zip(METHODS, series, strict=True)):
            mine = [g for g in groups if g["method"] == method and g[key].mean is not None]
            centres, heights, errors = series[label]
            offset = (j - 1) * 0.8 / 3
            assert centres == pytest.approx([("m1", "m2", "m3").index(g["track"]) + offset for g in mine])
            assert heights == pytest.approx([g[key].mean * scale for g in mine])
            assert errors == pytest.approx([(g[key].sd or 0.0) * scale for g in mine])  # one sd over seeds
    assert len(_bar_series(ax_regret)["DP"][0]) == 2 and len(_bar_series(ax_speed)["DP"][0]) == 3  # m3: no regret
    assert _bar_series(ax_regret)["DP"][2][0] == pytest.approx(100 * stat([0.0, 0.02]).sd)
    assert ax_speed.get_yscale() == "log" and _legend(ax_regret) == ["DP", "dp_simulated", "qlearning"]


def test_transfer_random_figure_draws_one_series_per_learner_with_error_bars(tmp_path):
    tracks = [{"n_tiles": n, "method": m, "finished": n != 40, "regret": stat([0.001 * n + 0.01 * (j + 1), 0.001 * n]),
               "speedup": stat([n + 10.0 * j, n + 10.0 * j + 4])} for n in (10, 40, 60) for j, m in
              enumerate(("dp", "qlearning"))]
    fig = transfer_random_figure(tracks, tmp_path / "t.png", labels={"dp": "DP"})
    assert _is_png(tmp_path / "t.png")
    ax_regret, ax_speed = fig.axes
    for ax, key, scale in ((ax_regret, "regret", 100.0), (ax_speed, "speedup", 1.0)):
        series = _errorbar_series(ax)
        assert list(series) == ["DP", "qlearning"]
        for j, (method, label) in enumerate(zip(("dp", "qlearning"), series, strict=True)):
            mine = [t for t in tracks if t["method"] == method]
            xs, ys, errors = series[label]
            assert xs == pytest.approx([t["n_tiles"] + 0.6 * (j - 0.5) for t in mine])
            assert ys == pytest.approx([t[key].mean * scale for t in mine])
            assert errors == pytest.approx([t[key].sd * scale for t in mine]) and all(e > 0 for e in errors)
        # the 40-tile track did not finish on some seed: a red cross on each learner's point
        crosses = [line for line in ax.get_lines() if line.get_marker() == "x" and len(line.get_xdata())]
        assert sorted(float(x) for line in crosses for x in line.get_xdata()) == pytest.approx([39.7, 40.3])
    assert "a seed's lap not finished" in _legend(ax_regret) and ax_speed.get_yscale() == "log"


def test_coarseness_figure_draws_error_bars_over_seeds(tmp_path):
    rows = [{"partition": "1x1x1", "goal_sets": 1, "hrl_steps": 30.5, "hrl_steps_sd": 1.5, "flat_steps": 20,
             "library_cpu_s": 2.0, "library_cpu_s_sd": 0.1, "abstract_cpu_s": 0.1, "method": "dp"},
            {"partition": "1x1x1", "goal_sets": 1, "hrl_steps": 33.0, "flat_steps": 20, "library_cpu_s": 2.0,
             "abstract_cpu_s": 0.5, "method": "qlearning"}]
    fig = coarseness_figure(rows, tmp_path / "c.png")
    assert _is_png(tmp_path / "c.png")
    ax_steps, ax_time, _ = fig.axes
    # one series per learner; the sd where a row has one, a bar of zero where it has none
    assert _errorbar_series(ax_steps) == {"HRL lap (dp)": ([1.0], [30.5], [1.5]),
                                          "HRL lap (qlearning)": ([1.0], [33.0], [0.0])}
    assert _errorbar_series(ax_time) == {
        "option library (dp)": ([1.0], [2.0], [pytest.approx(0.1)]), "abstract MDP (dp)": ([1.0], [0.1], [0.0]),
        "option library (qlearning)": ([1.0], [2.0], [0.0]), "abstract MDP (qlearning)": ([1.0], [0.5], [0.0])}
    colours = {c.get_label(): c.lines[0].get_color() for c in ax_steps.containers}
    assert colours == {"HRL lap (dp)": "tab:blue", "HRL lap (qlearning)": "tab:purple"}  # told apart by colour
    assert ax_steps.get_title() == "lap length (error bars: 1 sd over seeds)"


def test_learners_figure_without_any_speed_up_is_still_drawn(tmp_path):
    """A sweep with no flat baseline (HRL jobs only, no --baseline) has regret nowhere and speed-up nowhere: the
    figure is still written (a log axis over no positive value used to raise in savefig)."""
    groups = [{"track": t, "method": "dp", "regret": stat([None]), "speedup": stat([None])} for t in ("m1", "m2")]
    fig = learners_figure(groups, tmp_path / "l.png")
    assert _is_png(tmp_path / "l.png")
    ax_regret, ax_speed = fig.axes
    for ax in (ax_regret, ax_speed):
        assert {label: bars[1] for label, bars in _bar_series(ax).items()} == {"dp": []}  # a bar set, no bar in it
        assert [t.get_text() for t in ax.get_xticklabels()] == ["m1", "m2"]  # the tracks are still named
    assert ax_speed.get_yscale() == "linear"
