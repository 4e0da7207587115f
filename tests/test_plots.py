"""Figures (``ta_torch.plots``): the tile outlines follow the track geometry, and the figures are written as
non-empty PNGs with an equal aspect; no learning here (trajectories are drawn along the centre line)."""

from __future__ import annotations

import math

import pytest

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
    save_figures(standard_track("m4"), {}, tmp_path)
    assert _is_png(tmp_path / "figures" / "regions.png") and _is_png(tmp_path / "figures" / "laps.png")


def test_coarseness_figure_with_a_lap_not_finished(tmp_path):
    rows = [{"partition": "1x1x1", "goal_sets": 1, "hrl_steps": 30, "flat_steps": 20, "library_cpu_s": 2.0,
             "abstract_cpu_s": 0.1},
            {"partition": "3x3x2", "goal_sets": 18, "hrl_steps": None, "flat_steps": 20, "library_cpu_s": 20.0,
             "abstract_cpu_s": 0.5, "library_bytes": 2e6, "model_bytes": 5e5},
            {"partition": "5x5x4-airports-3x3x2-0.5m", "goal_sets": 100, "hierarchy": "airports", "hrl_steps": 25,
             "flat_steps": 20, "library_cpu_s": 30.0, "abstract_cpu_s": 0.9, "library_bytes": 8e7, "model_bytes": 1e7}]
    coarseness_figure(rows, tmp_path / "c.png")
    assert _is_png(tmp_path / "c.png")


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


def test_learners_and_transfer_random_figures_carry_error_bars(tmp_path):
    groups = [{"track": t, "method": m, "regret": stat([0.05, 0.07, None]), "speedup": stat([20.0, 30.0])}
              for t in ("m1", "m2") for m in ("dp", "dp_simulated", "qlearning")]
    groups.append({"track": "m3", "method": "dp", "regret": stat([None]), "speedup": stat([25.0])})  # not finished
    fig = learners_figure(groups, tmp_path / "l.png", labels={"dp": "DP"})
    assert _is_png(tmp_path / "l.png")
    bars = [c for c in fig.axes[0].containers if hasattr(c, "errorbar")]
    assert len(bars) == 3 and all(c.errorbar is not None for c in bars)  # one bar set per learner, with error bars
    assert sorted(len(c) for c in bars) == [2, 2, 2]  # m3's lap never finished: no regret bar there
    tracks = [{"n_tiles": n, "method": m, "finished": n != 40, "regret": stat([0.04, 0.06]),
               "speedup": stat([30.0, 35.0])} for n in (10, 40, 60) for m in ("dp", "qlearning")]
    transfer_random_figure(tracks, tmp_path / "t.png")
    assert _is_png(tmp_path / "t.png")


def test_coarseness_figure_draws_error_bars_over_seeds(tmp_path):
    rows = [{"partition": "1x1x1", "goal_sets": 1, "hrl_steps": 30.5, "hrl_steps_sd": 1.5, "flat_steps": 20,
             "library_cpu_s": 2.0, "library_cpu_s_sd": 0.1, "abstract_cpu_s": 0.1, "method": "dp"},
            {"partition": "1x1x1", "goal_sets": 1, "hrl_steps": 33.0, "flat_steps": 20, "library_cpu_s": 2.0,
             "abstract_cpu_s": 0.5, "method": "qlearning"}]
    coarseness_figure(rows, tmp_path / "c.png")
    assert _is_png(tmp_path / "c.png")


def test_learners_figure_without_any_speed_up_is_still_drawn(tmp_path):
    """A sweep with no flat baseline (HRL jobs only, no --baseline) has regret nowhere and speed-up nowhere: the
    figure is still written (a log axis over no positive value used to raise in savefig)."""
    groups = [{"track": t, "method": "dp", "regret": stat([None]), "speedup": stat([None])} for t in ("m1", "m2")]
    learners_figure(groups, tmp_path / "l.png")
    assert _is_png(tmp_path / "l.png")
