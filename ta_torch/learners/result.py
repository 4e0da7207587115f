"""The low-level learners' one small interface: a domain in, value tables at the grid nodes out
(``learner.learn(domain, true_values, log) -> LowLevelResult``)."""

from __future__ import annotations

from collections.abc import Callable

import torch


class LowLevelResult:
    """What a low-level learner returns.

    Attributes:
        q: ``(G, M, A)`` float32 action costs at the grid nodes (steps to go plus pseudo-cost); the policy of
            goal g is greedy on the interpolated ``q[g]``. A learner that returns ``successor`` may leave it to be
            built from them when it is first read.
        v_true: ``(G, M)`` float32 true cost (expected steps to terminate) of each goal's greedy policy, or
            ``None`` where it equals the policy's own value (the flat baseline: no pseudo-reward).
        stats: counters for reports (sweeps or updates, car steps, ...).
        successor: ``(M, G)`` float32 successor-state values ``U`` (value iteration): ``q[g, n, a]`` is
            ``min(1 + U[row(n, a), g], cap)`` (``learners.vi_sweep.successor_rows``), or None.
    """

    def __init__(self, q: torch.Tensor | None, v_true: torch.Tensor | None, stats: dict | None = None,
                 successor: torch.Tensor | None = None, expand: Callable[[torch.Tensor], torch.Tensor] | None = None):
        if q is None and (successor is None or expand is None):
            raise ValueError("LowLevelResult needs q, or successor values and how to expand them")
        self._q, self.v_true, self.stats = q, v_true, dict(stats or {})
        self.successor, self._expand = successor, expand

    @property
    def q(self) -> torch.Tensor:
        if self._q is None:
            self._q = self._expand(self.successor)
        return self._q


Logger = Callable[[str, float, int], None]


def no_log(tag: str, value: float, step: int) -> None:
    return None
