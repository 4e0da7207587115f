"""Progress lines (``ta_torch.progress``): paced by a (fake) clock, one whole line each, stage names scoped."""

from __future__ import annotations

import logging

import pytest

from ta_torch import progress
from ta_torch.progress import Heartbeat, Progress, configure, duration, scope


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def lines(caplog):
    caplog.set_level(logging.INFO, logger="ta_torch.progress")
    yield lambda: [r.getMessage() for r in caplog.records if r.name == "ta_torch.progress"]
    configure(progress.DEFAULT_EVERY_S)


def test_a_line_every_interval_with_rate_and_eta(lines):
    clock = Clock()
    p = Progress("vi", total=100, every_s=10, unit="sweeps", clock=clock)
    for _ in range(40):
        clock.now += 1
        p.update()
    p.close()
    out = lines()
    assert out[0] == "vi: 10/100 sweeps (10%), 1 /s, elapsed 10s, ETA 1m30s"
    assert len(out) == 5  # at 10, 20, 30, 40 s, and the closing line
    assert out[-1] == "vi: done 40/100 sweeps in 40s (1 /s)"
    assert all("\r" not in line and "\n" not in line for line in out)


def test_short_loops_and_disabled_progress_print_nothing(lines):
    clock = Clock()
    with Progress("quick", total=3, every_s=10, clock=clock) as p:
        p.update(3)
    configure(0)
    slow = Progress("off", total=10, clock=clock)
    clock.now += 1000
    slow.update(10)
    slow.close()
    assert lines() == []


def test_unknown_total_and_scoped_names(lines):
    clock = Clock()
    with scope("hrl"):
        p = Progress("abstract", every_s=5, clock=clock)
        same = Progress("hrl", every_s=5, clock=clock)
    assert p.stage == "hrl/abstract" and same.stage == "hrl"
    clock.now += 5
    p.update(50)
    assert lines() == ["hrl/abstract: 50, 10 /s, elapsed 5s"]
    assert Progress("x").stage == "x"  # the scope ended


def test_heartbeat_passes_calls_on_and_prints_the_latest_values(lines):
    clock, seen = Clock(), []
    beat = Heartbeat("flat", lambda *a: seen.append(a), every_s=10, max_tags=2, clock=clock)
    beat("vi/max_delta", 0.5, 1)
    beat("vi/max_delta_p", 0.25, 1)
    beat("vi/sweeps", None, 1)  # None values are passed on but not printed
    clock.now += 10
    beat("vi/max_delta", 0.125, 2)
    assert seen == [("vi/max_delta", 0.5, 1), ("vi/max_delta_p", 0.25, 1), ("vi/sweeps", None, 1),
                    ("vi/max_delta", 0.125, 2)]
    assert lines() == ["flat: elapsed 10s, vi/max_delta_p=0.25 @ 1, vi/max_delta=0.125 @ 2"]


def test_durations_and_bad_arguments():
    assert [duration(s) for s in (7, 125, 3725)] == ["7s", "2m05s", "1h02m"]
    with pytest.raises(ValueError, match="progress.every_s must be a number of seconds"):
        configure("often")
    with pytest.raises(ValueError, match="non-negative integer or None"):
        Progress("x", total=-1)
