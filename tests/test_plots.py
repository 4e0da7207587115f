"""Figures (``ta_torch.plots``): the tile outlines follow the track geometry, and the figures are written as
non-empty PNGs with an equal aspect; no learning here (trajectories are drawn along the centre line)."""

from __future__ import annotations

import math

import pytest

from ta_torch.plots import coarseness_figure, plot_laps, save_figures, tile_outline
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
