"""Statistics over the seeds of a group (``Stat``, ``percentile``) and the grouping of a report's rows."""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable
from dataclasses import dataclass

from ta_torch.report.jobs import HRL_METHODS, PEER_METHODS, Row

# ---- statistics over the seeds of a group ----

@dataclass
class Stat:
    """The values a group's jobs gave (laps not finished and missing stages left out) and how many jobs it has."""

    values: list[float]
    n: int

    @property
    def mean(self) -> float | None:
        return statistics.fmean(self.values) if self.values else None

    @property
    def sd(self) -> float | None:
        """The sample standard deviation (n - 1); None under two values."""
        return statistics.stdev(self.values) if len(self.values) > 1 else None

    @property
    def lo(self) -> float | None:
        return min(self.values) if self.values else None

    @property
    def hi(self) -> float | None:
        return max(self.values) if self.values else None


def stat(values: list[float | None]) -> Stat:
    return Stat([v for v in values if v is not None], len(values))


def percentile(values: list[float], q: float) -> float | None:
    """The ``q``-th percentile (0-100) by linear interpolation between order statistics (numpy's default)."""
    if not values:
        return None
    ordered = sorted(values)
    pos = (len(ordered) - 1) * q / 100
    lo = math.floor(pos)
    hi = min(lo + 1, len(ordered) - 1)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (pos - lo)


# ---- grouping ----

def group_rows(rows: list[Row], key: Callable[[Row], tuple]) -> dict[tuple, list[Row]]:
    """Rows by ``key``, in the order the keys first appear."""
    out: dict[tuple, list[Row]] = {}
    for row in rows:
        out.setdefault(key(row), []).append(row)
    return out


def method_order(method: str) -> int:
    order = ["flat", *HRL_METHODS, *PEER_METHODS]
    return order.index(method) if method in order else len(order)


def by_track_and_method(rows: list[Row]) -> dict[tuple, list[Row]]:
    groups = group_rows(rows, lambda r: (r.track, r.method))
    tracks = list(dict.fromkeys(r.track for r in rows))
    return dict(sorted(groups.items(), key=lambda kv: (tracks.index(kv[0][0]), method_order(kv[0][1]))))


def rows_with_hrl(rows: list[Row]) -> list[Row]:
    return [r for r in rows if r.hrl is not None]
