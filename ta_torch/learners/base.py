"""The low-level learners' one small interface: a domain in, value tables at the grid nodes out."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor

import torch

from ta_torch.domain import ACTIONS, stall_mask
from ta_torch.grid import Corners, interpolate

# Near-ties between actions are broken toward speeding up, then toward going straight, never by action
# order: an option is indifferent to how it crosses its exit edge as long as it takes as few steps, and
# argmin's first-index rule (action 0: turn right and slow down) would make options needlessly slow.
ACTION_PREFERENCE = (1e-3 * (ACTIONS % 3) + 5e-4 * (ACTIONS // 3 == 1)).float()

# A cost no real path reaches: nodes that cannot reach a terminal, and options cut off at the step limit.
DEFAULT_CAP = 1.0e4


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
            ``min(1 + U[row(n, a), g], cap)`` (``learners.value_iteration.successor_rows``), or None.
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


def action_costs(q: torch.Tensor, corners: Corners, goal: torch.Tensor | None = None) -> torch.Tensor:
    """Interpolated action costs: ``(N, A)`` for per-car goals ``goal (N,)``, else ``(G, N, A)``."""
    return interpolate(q, corners, goal)


def greedy(costs: torch.Tensor, speed: torch.Tensor, crash_ahead: torch.Tensor | None = None) -> torch.Tensor:
    """Greedy actions ``(..., N)`` from costs ``(..., N, A)``, never staying stopped at zero speed (``stall_mask``:
    standing still, and speeding up straight on where ``crash_ahead (N,)`` says that crashes)."""
    masked = costs.masked_fill(stall_mask(speed, crash_ahead), float("inf"))
    # min's indices: argmin's (the first minimum, documented for both), some 1.5x faster on CPU
    return (masked - ACTION_PREFERENCE.to(costs.dtype)).min(-1).indices


def node_stall_mask(domain) -> torch.Tensor:
    """``(1, M, A)``: ``stall_mask`` at a domain's M grid nodes (a zero-speed node may not keep speed zero)."""
    speed = torch.zeros(domain.n_nodes, dtype=torch.float64)
    for block in domain.blocks():
        speed[block.nodes] = block.state[:, 3]
    return stall_mask(speed)[None]


@contextlib.contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """Torch ops on ``n`` intra-op threads inside (restored after; None: leave them as they are)."""
    threads = torch.get_num_threads()
    if n is not None:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def single_threaded_ops() -> contextlib.AbstractContextManager:
    """Torch ops on one thread inside (restored after). The learners' batched ops are small (a slab that fits the
    cache): splitting each over threads costs more than it saves, and on a machine whose cores are busy OpenMP's
    waiting threads make a run many times slower. Parallel work goes to ``map_workers`` instead."""
    return torch_threads(1)


def map_workers(fn: Callable, items: Iterable, workers: int) -> list:
    """``[fn(x) for x in items]``, on ``workers`` Python threads when more than one (torch releases the GIL inside its
    ops, so independent jobs, such as the two tile types' option sets, run side by side). CPU times measured inside
    ``fn`` must be the thread's own (``time.thread_time``)."""
    items = list(items)
    if workers <= 1 or len(items) <= 1:
        return [fn(x) for x in items]
    with ThreadPoolExecutor(max_workers=min(workers, len(items))) as pool:
        return list(pool.map(fn, items))
