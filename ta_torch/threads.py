"""Threads for torch ops and for independent jobs: ``torch_threads``, ``single_threaded_ops``, ``map_workers``."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor

import torch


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
