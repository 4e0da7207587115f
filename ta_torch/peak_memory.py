"""Peak resident memory of the process during a stage (``PeakRSS``), for ``results.json``.

What is measured: the process's resident set size (RSS: its pages in RAM, shared libraries included, swap not), as
Linux reports it. A daemon thread reads ``/proc/self/statm`` every ``interval_s`` while the stage runs; the peak is
the largest reading, or ``getrusage``'s ``ru_maxrss`` (the kernel's exact high-water mark of the process) when that
rose during the stage, since then the process's peak fell inside it. A peak shorter than the interval that leaves no
trace in ``ru_maxrss`` (a stage after a larger one) can be missed. ``rss_before_mib`` is the RSS when the stage began:
``peak_rss_mib - rss_before_mib`` is what the stage added. Where ``/proc`` cannot be read (not Linux), ``ru_maxrss``
alone is used and the figures are None when even that is missing.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

try:
    import resource
except ImportError:  # not on POSIX
    resource = None

MIB = 2**20
DEFAULT_INTERVAL_S = 0.05


def current_rss_bytes() -> int | None:
    """The process's resident set size now, from ``/proc/self/statm`` (None where it cannot be read)."""
    try:
        return int(Path("/proc/self/statm").read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return None


def max_rss_bytes() -> int | None:
    """The process's peak resident set size so far (``ru_maxrss``, KiB on Linux), or None."""
    if resource is None:
        return None
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


class PeakRSS:
    """A context manager that measures the peak RSS of the process while its block runs.

    ``with PeakRSS() as peak: ...`` then ``peak.summary()`` gives ``{"peak_rss_mib", "rss_before_mib"}``.

    Args:
        interval_s: seconds between two readings of ``/proc/self/statm`` (> 0).
    """

    def __init__(self, interval_s: float = DEFAULT_INTERVAL_S):
        if not interval_s > 0:
            raise ValueError(f"interval_s must be > 0; got {interval_s!r}")
        self.interval_s = interval_s
        self.before: int | None = None
        self.peak: int | None = None
        self._max_before: int | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _sample(self) -> None:
        rss = current_rss_bytes()
        if rss is not None:
            self.peak = rss if self.peak is None else max(self.peak, rss)

    def _loop(self) -> None:
        while not self._stop.wait(self.interval_s):
            self._sample()

    def __enter__(self) -> PeakRSS:  # noqa: PYI034 - Python 3.10 has no typing.Self
        self._max_before = max_rss_bytes()
        self.before = current_rss_bytes()
        self.peak = self.before
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="peak-rss", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self._sample()
        high = max_rss_bytes()
        if high is not None and (self._max_before is None or high > self._max_before):
            self.peak = high if self.peak is None else max(self.peak, high)  # the process's peak was in the block

    def summary(self) -> dict:
        """``{"peak_rss_mib": ..., "rss_before_mib": ...}`` (MiB, None where unmeasured)."""
        def mib(value: int | None) -> float | None:
            return None if value is None else round(value / MIB, 1)

        return {"peak_rss_mib": mib(self.peak), "rss_before_mib": mib(self.before)}
