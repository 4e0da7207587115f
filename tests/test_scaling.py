"""The scaling report (``report.scaling``) on hand-written results: the least-squares slope on log-log axes, the
table per track size and kind, its auto-detection and its figure."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

from ta_torch.report import write_report
from ta_torch.report.scaling import loglog_fit

SIZES = (24, 50, 100, 200, 400)


def _csv(path: Path) -> list[dict]:
    with path.open() as f:
        return list(csv.DictReader(f))


def _job(folder: Path, name: str, n: int, seed: int, lap: bool, flat: dict | None = None, hrl: dict | None = None):
    k = (n - 4) // 2
    tiles = "L" + "S" * k + "LL" + "S" * k + "L" if lap else "S" * (n - 1) + "L"  # closes() tells them apart
    tiles = tiles[seed:] + tiles[:seed]  # each track seed its own tiles (a cyclic shift of a lap is a lap)
    config = {"seed": 0, "low_level": {"_target_": "ta_torch.learners.settings.ValueIteration"},
              "track": {"name": f"random_{n}_{seed}", "n_tiles": n, "seed": seed, "closed": lap}}
    results = {"track": tiles, "config": config}
    if flat is not None:
        results["flat"] = {"steps": 100, "finished": True, "wall_s": flat["cpu_s"], **flat}
    if hrl is not None:
        results["hrl"] = {"steps": 104, "finished": True, "wall_s": hrl["cpu_s"], "partition": "5x5x4",
                          "abstract": {"name": "dp", "precompute": True},
                          "library": {"path": "lib.safetensors", "loaded": True, "cpu_s": 95.0}, **hrl}
    (folder / name).mkdir(parents=True)
    (folder / name / "results.json").write_text(json.dumps(results))


def test_loglog_fit_recovers_a_power_law_and_refuses_one_size():
    fit = loglog_fit([(n, 3.0 * n ** 1.5) for n in SIZES])
    assert fit.slope == pytest.approx(1.5) and fit.at(100) == pytest.approx(3.0 * 100 ** 1.5) and fit.n == 5
    # least squares, not the end points: log-symmetric noise around n^1 leaves the slope at 1
    noisy = [(n, n * f) for n in SIZES for f in (0.5, 2.0)]
    assert loglog_fit(noisy).slope == pytest.approx(1.0)
    xs, ys = [math.log(n) for n in SIZES], [math.log(v) for v in (1.0, 3.0, 2.0, 7.0, 5.0)]
    mx, my = sum(xs) / 5, sum(ys) / 5
    slope = sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sum((x - mx) ** 2 for x in xs)
    assert loglog_fit(list(zip(SIZES, (1.0, 3.0, 2.0, 7.0, 5.0)))).slope == pytest.approx(slope)
    assert loglog_fit([(50, 1.0), (50, 2.0)]) is None and loglog_fit([(50, 1.0), (100, None)]) is None
    assert loglog_fit([(50, 1.0), (100, 0.0), (200, 4.0)]).slope == pytest.approx(1.0)  # a zero has no logarithm


def test_scaling_report_per_size_and_kind_with_slopes_and_figure(tmp_path):
    """Flat CPU ~ tiles, flat memory ~ tiles, the abstract stage ~ sqrt(tiles); the 400-tile flat stage not run."""
    k = 0
    for n in SIZES:
        for lap in (True, False):
            for seed in (1, 2):
                scale = 1.0 + 0.1 * (seed - 1.5)  # seeds differ by the same factor at every size: slopes exact
                if n < 400:
                    _job(tmp_path, f"{k}_flat", n, seed, lap,
                         flat={"cpu_s": 0.5 * n * scale, "peak_rss_mib": 40.0 * n * scale, "rss_before_mib": 300.0})
                    k += 1
                _job(tmp_path, f"{k}_dp", n, seed, lap,
                     hrl={"cpu_s": 0.1 * math.sqrt(n) * scale, "drive_cpu_s": 0.02 * n * scale,
                          "option_model": {"built": [], "loaded": ["SS"], "cpu_s": 14.0},
                          "peak_rss_mib": 900.0 * scale, "rss_before_mib": 600.0})
                k += 1
    md = write_report(tmp_path).read_text()  # auto: random tracks reaching 200 tiles or more
    assert md.startswith("# scaling report") and "![scaling](scaling.png)" in md
    rows = {(r["tiles"], r["kind"]): r for r in _csv(tmp_path / "scaling.csv")}
    assert list(rows) == [(str(n), kind) for n in SIZES for kind in ("lap", "course")]
    r100 = rows[("100", "lap")]
    assert r100["track seeds"] == "1,2" and float(r100["flat CPU s"]) == pytest.approx(50.0)
    assert float(r100["flat peak MiB"]) == pytest.approx(4000.0) and float(r100["option model CPU s"]) == 14.0
    assert float(r100["regret"]) == pytest.approx(4 / 104, abs=1e-4)
    assert float(r100["speed-up"]) == pytest.approx(50.0, rel=1e-3)  # 0.5 n / (0.1 sqrt(n)) at n = 100, each seed
    # end to end: 0.5 n / (0.1 sqrt(n) + 0.02 n) = 50 / 3 at n = 100, each seed
    assert float(r100["speed-up end to end"]) == pytest.approx(50.0 / 3.0, rel=1e-3)
    assert rows[("400", "course")]["flat CPU s"] == "not run" and rows[("400", "course")]["speed-up"] == ""
    assert "| 400 | course | 1,2 | not run |" in md
    slopes = {r["quantity"]: r for r in _csv(tmp_path / "scaling_fits.csv")}
    assert float(slopes["flat CPU s"]["slope"]) == pytest.approx(1.0, abs=1e-3)
    assert slopes["flat CPU s"]["jobs"] == "16" and slopes["flat CPU s"]["tiles"] == "24-200"
    assert float(slopes["abstract CPU s"]["slope"]) == pytest.approx(0.5, abs=1e-3)
    assert float(slopes["lap controller CPU s"]["slope"]) == pytest.approx(1.0, abs=1e-3)
    assert float(slopes["option model CPU s"]["slope"]) == pytest.approx(0.0, abs=1e-3)
    assert float(slopes["flat peak MiB"]["slope"]) == pytest.approx(1.0, abs=1e-3)
    assert float(slopes["HRL peak MiB"]["slope"]) == pytest.approx(0.0, abs=1e-3)
    assert float(slopes["flat CPU s"]["at 100 tiles"]) == pytest.approx(50.0, rel=1e-2)
    assert "| flat CPU s | 16 | 24-200 | 1.00 |" in md
    assert (tmp_path / "scaling.png").stat().st_size > 10_000


def test_results_without_peak_memory_still_report(tmp_path):
    """Older results (no peak_rss_mib): the memory columns read '-', and the kind is chosen explicitly."""
    for n in (24, 50):
        _job(tmp_path, f"{n}_flat", n, 1, False, flat={"cpu_s": float(n)})
        _job(tmp_path, f"{n}_dp", n, 1, False, hrl={"cpu_s": 0.5, "drive_cpu_s": 1.0})
    assert write_report(tmp_path).name == "report_transfer_random.md"  # no track of 200 tiles: not auto-detected
    md = write_report(tmp_path, "scaling").read_text()
    row = {r["tiles"]: r for r in _csv(tmp_path / "scaling.csv")}["50"]
    assert row["flat peak MiB"] == "" and row["option model CPU s"] == "" and "| 50 | course | 1 | 50.0 |" in md
    assert float(row["speed-up"]) == 100.0
    assert float(row["speed-up end to end"]) == pytest.approx(50.0 / 1.5, rel=1e-3)  # the controller's 1 s counted
