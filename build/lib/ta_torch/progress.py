"""Progress lines for long loops, through ``logging`` (one whole line each: no carriage returns, no bars).

A line is printed at most every ``every_s`` seconds, so the Hydra log file (``<run dir>/app.log``) and a CI log
show a long stage moving without being flooded; loops that end before the first interval print nothing.

    progress = Progress("vi", total=n_blocks)     # stage name, items to do (None: unknown)
    for block in blocks:
        ...
        progress.update(1)                         # cheap: one clock read, a line only when due
    progress.close()                               # a closing line, if the loop ran long enough to print one

prints, through the ``ta_torch.progress`` logger at INFO::

    flat/vi: 12/54 (22%), 0.41 /s, elapsed 29s, ETA 1m42s
    flat/vi: done 54/54 in 2m11s (0.41 /s)

The ``flat/`` prefix comes from ``scope("flat")``, which the app wraps around each stage, so a learner only names
its own loop. ``configure(every_s)`` sets the default interval (the app sets it from ``progress.every_s``; 0 or
None switches progress lines off). ``Heartbeat`` wraps a ``log(tag, value, step)`` learning-curve callback and
prints the latest values at the same pace, which gives long loops a pulse without touching their code.
"""

from __future__ import annotations

import contextlib
import contextvars
import logging
import time
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from typing_extensions import Self  # typing.Self from Python 3.11

log = logging.getLogger("ta_torch.progress")

DEFAULT_EVERY_S = 10.0
_every_s: float | None = DEFAULT_EVERY_S
_scope: contextvars.ContextVar[tuple[str, ...]] = contextvars.ContextVar("ta_torch_progress_scope", default=())


def configure(every_s: float | None) -> None:
    """Set the default seconds between progress lines; ``None`` or ``<= 0`` switches them off."""
    global _every_s
    if every_s is not None and (isinstance(every_s, bool) or not isinstance(every_s, (int, float))):
        raise ValueError(f"progress.every_s must be a number of seconds (0 or null: off); got {every_s!r}")
    _every_s = float(every_s) if every_s is not None and every_s > 0 else None


@contextlib.contextmanager
def scope(name: str) -> Iterator[None]:
    """Prefix the stage names of every ``Progress`` and ``Heartbeat`` made inside with ``name/``."""
    token = _scope.set((*_scope.get(), name))
    try:
        yield
    finally:
        _scope.reset(token)


def _qualified(stage: str) -> str:
    names = _scope.get()
    if names and names[-1] == stage:  # Progress("flat") inside scope("flat") prints "flat", not "flat/flat"
        return "/".join(names)
    return "/".join((*names, stage))


def _resolve_every(every_s: float | None) -> float | None:
    if every_s is None:
        return _every_s
    return float(every_s) if every_s > 0 else None


def duration(seconds: float) -> str:
    """``7`` -> ``7s``, ``125`` -> ``2m05s``, ``3725`` -> ``1h02m``."""
    seconds = max(0, round(seconds))
    if seconds < 60:
        return f"{seconds}s"
    if seconds < 3600:
        return f"{seconds // 60}m{seconds % 60:02d}s"
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m"


def _rate(per_s: float) -> str:
    return f"{per_s:.3g} /s"


class Progress:
    """Periodic progress lines for one loop.

    Args:
        stage: what the loop does (``"vi"``, ``"qlearning"``, ``"abstract"``); prefixed by the enclosing ``scope``.
        total: items the loop will do, or None when unknown (no percentage, no ETA).
        every_s: seconds between lines; None takes the default from ``configure``; ``<= 0`` prints nothing.
        unit: the items' name in the rate (``"sweeps"``, ``"steps"``); empty for none.
        clock: seconds, monotonic (tests pass a fake one).
    """

    def __init__(self, stage: str, total: int | None = None, every_s: float | None = None, unit: str = "",
                 clock: Callable[[], float] = time.monotonic):
        if total is not None and (isinstance(total, bool) or not isinstance(total, int) or total < 0):
            raise ValueError(f"Progress total must be a non-negative integer or None; got {total!r}")
        self.stage = _qualified(stage)
        self.total = total
        self.every_s = _resolve_every(every_s)
        self.unit = f" {unit}" if unit else ""
        self.clock = clock
        self.done = 0
        self.lines = 0
        self.closed = False
        self.start = self.last = clock()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def update(self, n: int = 1) -> None:
        """Count ``n`` more items done; print a line if ``every_s`` has passed since the last one."""
        self.done += n
        if self.every_s is None:
            return
        now = self.clock()
        if now - self.last >= self.every_s:
            self.last = now
            self.lines += 1
            log.info("%s", self.line(now))

    def line(self, now: float | None = None) -> str:
        """The progress line as it would be printed now."""
        now = self.clock() if now is None else now
        elapsed = now - self.start
        per_s = self.done / elapsed if elapsed > 0 else 0.0
        if self.total is None:
            return f"{self.stage}: {self.done}{self.unit}, {_rate(per_s)}, elapsed {duration(elapsed)}"
        share = f" ({100 * self.done / self.total:.0f}%)" if self.total else ""
        eta = duration((self.total - self.done) / per_s) if per_s > 0 and self.done <= self.total else "?"
        return (f"{self.stage}: {self.done}/{self.total}{self.unit}{share}, {_rate(per_s)}, "
                f"elapsed {duration(elapsed)}, ETA {eta}")

    def close(self) -> None:
        """Print a closing line when the loop printed at least one line (short loops stay quiet). Idempotent."""
        if self.closed:
            return
        self.closed = True
        if self.every_s is None or self.lines == 0:
            return
        now = self.clock()
        elapsed = now - self.start
        per_s = self.done / elapsed if elapsed > 0 else 0.0
        of = f"/{self.total}" if self.total is not None else ""
        log.info("%s: done %d%s%s in %s (%s)", self.stage, self.done, of, self.unit, duration(elapsed), _rate(per_s))


class Heartbeat:
    """A ``log(tag, value, step)`` callback that passes every call on and, every ``every_s`` seconds, prints the
    latest value of the most recently logged tags, e.g. ``library: elapsed 40s, options_L/vi/max_delta=0.012 @ 212``.

    Args:
        stage: the name printed first (prefixed by the enclosing ``scope``).
        log_fn: the callback to pass calls on to (TensorBoard), or None.
        every_s: as for ``Progress``.
        max_tags: how many of the latest tags a line shows.
        clock: seconds, monotonic.
    """

    def __init__(self, stage: str, log_fn: Callable[[str, float, int], None] | None = None,
                 every_s: float | None = None, max_tags: int = 3, clock: Callable[[], float] = time.monotonic):
        self.stage = _qualified(stage)
        self.log_fn = log_fn
        self.every_s = _resolve_every(every_s)
        self.max_tags = max_tags
        self.clock = clock
        self.latest: dict[str, tuple[float, int]] = {}
        self.start = self.last = clock()

    def __call__(self, tag: str, value: float, step: int) -> None:
        if self.log_fn is not None:
            self.log_fn(tag, value, step)
        if self.every_s is None or value is None:
            return
        self.latest.pop(tag, None)  # re-insert: the dict keeps tags in the order last logged
        self.latest[tag] = (value, step)
        now = self.clock()
        if now - self.last >= self.every_s:
            self.last = now
            recent = list(self.latest.items())[-self.max_tags:]
            values = ", ".join(f"{t}={v:.4g} @ {s}" for t, (v, s) in recent)
            log.info("%s: elapsed %s, %s", self.stage, duration(now - self.start), values)
