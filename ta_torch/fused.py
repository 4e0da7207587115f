"""The compiled path (numba): the option executor's step and Algorithm 1's batched step as one loop over cars each,
where torch runs some forty tensor operations a step, each a pass over memory. The kernels are in
``ta_torch.fused_kernels``; this module binds them to an executor and a learner.

``FusedStep`` is ``OptionExecutor.step`` for a library whose two option sets act on successor values in one merged
numbering (``merged.MergedTables``): per car, in one pass, its option-frame state (``frames.TrackFrames.to_local``),
its grid corners (``grid.PlanarLocator``), the nine interpolated action costs ``min(1 + U, cap)`` of its option
(``option_tables.successor_costs``), the greedy action with the stall rule (``learners.actions.greedy``), recoded for a
mirrored tile (``frames.recode_action``), the track step (``sim.track_step``) and, for a stopped car whose speeding
up straight on crashed, the choice without it and the step again. ``AlgorithmOne`` is the rest of
``abstract.qlearning._Run``'s step: the entering cars' cells, true costs and scores, the completion update (the
targets of one entry reduced to their mean, summed in car order), the entry records, the option choices and the
restarts; the random draws stay torch's (``torch.Generator``), in the same order. Algorithm 1 reaches it through
``abstract.steps.CompiledSteps``.

The same operations on the same numbers in the same order as the torch path, so the same results bit for bit
(IEEE arithmetic: no fast math, no fused multiply-add); ``tests/test_fused.py`` compares the two on every kind of
car and on whole runs of Algorithm 1. The loops over cars run in chunks on torch's thread count.

The kernels are compiled once per machine into numba's cache (beside ``fused_kernels.py``, or the user's cache
where that is not writable) and loaded by ``warm_up``, which the experiment calls before any timed stage. Without
numba, or with ``TA_TORCH_FUSED=0`` in the environment, ``available()`` is False and everything runs its torch path.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterator

import numpy as np
import torch

import ta_torch.fused_kernels as kernels
from ta_torch.learners.actions import DEFAULT_CAP
from ta_torch.sim import StepResult
from ta_torch.track import TileRows

try:
    import numba
except ImportError:  # pragma: no cover - numba is a dependency; this keeps the torch path usable without it
    numba = None

_ENABLED = numba is not None and os.environ.get("TA_TORCH_FUSED", "1") != "0"


def available() -> bool:
    """Whether the compiled path (numba) runs: numba imported and not switched off by ``TA_TORCH_FUSED=0``."""
    return _ENABLED


@contextlib.contextmanager
def disabled() -> Iterator[None]:
    """The torch path inside, not the compiled path (for executors and learners made inside): to compare the two,
    or to profile torch."""
    global _ENABLED
    before, _ENABLED = _ENABLED, False
    try:
        yield
    finally:
        _ENABLED = before


def warm_up() -> float:
    """Compile (numba), or load from numba's cache, every kernel for the argument types the engine passes, on empty
    batches: a caller runs this before a timed stage (loading them takes a few tenths of a second, compiling
    them the first time on a machine some seconds). Returns the seconds it took; 0 without numba."""
    if not _ENABLED:
        return 0.0
    start = time.perf_counter()
    set_threads()
    f8, i8, f4 = np.float64, np.int64, np.float32
    z = lambda *shape, dtype=f8: np.zeros(shape, dtype=dtype)
    locator = (z(4), z(4), z(6, 2), z(2, 3), z(2, dtype=i8))
    cars = [z(0, dtype=i8) for _ in range(6)]  # tile, cell, goal, limit, option age, lap age
    k = kernels
    k.executor_step(z(0, 4), z(0, dtype=i8), z(0, dtype=i8), z(1, 6), z(1, 8), z(1, dtype=i8), *locator,
                    z(1, 9, dtype=np.int32), z(1, dtype=f4), f4(1.0), 1, z(0, 4), z(0, dtype=i8), z(0, dtype=np.int8))
    k.entering(z(0, 4), z(0, dtype=i8), z(0, dtype=i8), z(0, dtype=i8), z(1, 6), z(1, dtype=i8), z(3), *locator,
               z(1, dtype=i8), z(1, 1, dtype=f4), z(1, dtype=f4), z(1, dtype=f4), 1, z(0, dtype=i8), z(0, 1, dtype=f4),
               z(0, 1, dtype=f4), z(0, dtype=f4))
    k.update_completion(z(0, dtype=np.int8), *cars, 1, z(0, dtype=f4), 1, 1, z(1, dtype=f4), z(1, dtype=f4), f4(1.0),
                        f4(0.1), z(1, dtype=f4), z(1, dtype=f4), z(0, dtype=i8), z(0, dtype=np.bool_))
    k.record_entries(z(1, 4), z(1, 1, dtype=f4), z(1, dtype=i8), z(0, 4), z(0, dtype=i8), z(0, dtype=i8),
                     z(0, 1, dtype=f4), 1, 1)
    k.choose_options(z(0, 1, dtype=f4), z(0, 1, dtype=f4), z(0, dtype=i8), z(0, dtype=f4), f4(1.0), z(0, dtype=i8))
    k.option_limits(z(0, 1, dtype=f4), z(0, dtype=i8), f4(1.0), f4(1.0), z(0, dtype=i8))
    k.entry_corners(z(0, 1, dtype=np.uint8), z(0, 1, dtype=np.int32), z(0, 1, 2, dtype=f4), z(2), z(4, dtype=i8),
                    z(1, dtype=i8), 1, z(0, 1, 4, dtype=np.int32), z(0, 1, 4, dtype=f4))
    k.entry_backup(z(0, 1, dtype=np.uint8), z(0, 1, dtype=np.int32), z(0, 1, 4, dtype=np.int32), z(0, 1, 4, dtype=f4),
                   z(1, dtype=f4), 1.0, z(0, dtype=f4))
    k.sample_entries(z(1, dtype=i8), z(1, 4), z(1, 1, dtype=f4), 0, z(0, dtype=i8), z(0, dtype=np.bool_), z(4),
                     z(1, dtype=f4), 1, 1, z(0, 4), z(0, dtype=i8), z(0, dtype=i8), z(0, 1, dtype=f4))
    k.assign_going(*[z(0, dtype=i8) for _ in range(8)])
    k.assign_restart(z(0, dtype=i8), z(0, 4), *[z(0, dtype=i8) for _ in range(4)], z(0, 4),
                     *[z(0, dtype=i8) for _ in range(6)])
    return time.perf_counter() - start


_POOL_STARTED = False



def set_threads() -> None:
    """The compiled path's loops (numba) run on as many threads as torch's ops (``torch.set_num_threads``, the learners'
    ``threads``), at most numba's pool. Numba's OpenMP pool is torch's (one libgomp in the process): starting it
    sets the process's OpenMP thread count to numba's default, so the first call starts it and gives torch its
    count back."""
    global _POOL_STARTED
    threads = torch.get_num_threads()
    if not _POOL_STARTED:
        kernels.start_pool(np.zeros(1, dtype=np.int64))
        torch.set_num_threads(threads)
        _POOL_STARTED = True
    numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))


class FusedStep:
    """``OptionExecutor.step`` of one executor on the compiled path (module docstring): built from its frames, its
    simulator's tile table and its merged tables, which it reads in place (numpy views of the same memory)."""

    def __init__(self, executor):
        merged = executor.merged
        locator = merged.locator
        self.n_tiles = executor.sim.n_tiles
        self.poses = executor.frames.poses.contiguous().numpy()
        self._sim = TileRows(executor.sim.table).rows.numpy()  # (K + 1, 8): the simulator's tile constants
        self.turn = executor.turn_code.contiguous().numpy()
        exact = np.array([[float(p), n, s] for p, n, s in locator.exact], dtype=np.float64).reshape(-1, 3)
        # where a state lies on the merged grids: (low, spacing, columns, exact dimensions, node offsets)
        self.locator = (locator.low.numpy(), locator.spacing.numpy(), locator.columns.numpy(), exact,
                        merged.node_offset.numpy())
        self._merged = merged
        # the options' own tables are read on the first step: a stage that reads true costs only (the DP on its
        # stored option model) never holds them
        self._tables: tuple[np.ndarray, np.ndarray] | None = None
        self._cap = np.float32(DEFAULT_CAP)

    def _successors(self) -> tuple[np.ndarray, np.ndarray]:
        """The merged successor positions ``(M_S + M_L, 9)`` and values (flat), placed on first use."""
        if self._tables is None:
            self._tables = self._merged.action_index.numpy(), self._merged.part("succ").view(-1).numpy()
        return self._tables

    def true_tables(self) -> tuple[np.ndarray, np.ndarray]:
        """``(M_S + M_L,)`` rows of every node in the merged true costs ``(R, G)`` (read on first use)."""
        return self._merged.true_rows.numpy(), self._merged.part("v_true").numpy()

    def codes(self, state: torch.Tensor, tile: torch.Tensor, goal: torch.Tensor
              ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """New states ``(N, 4)``, tiles ``(N,)`` and outcome codes ``(N,)`` int8 (0 stay, 1 advance, 2 finish,
        3 crash) of cars following option ``goal`` for one step."""
        set_threads()
        n = state.shape[0]
        out_state = torch.empty(n, 4, dtype=torch.float64)
        out_tile = torch.empty(n, dtype=torch.long)
        code = torch.empty(n, dtype=torch.int8)
        kernels.executor_step(state.contiguous().numpy(), tile.contiguous().numpy(), goal.contiguous().numpy(),
                              self.poses, self._sim, self.turn, *self.locator, *self._successors(), self._cap,
                              self.n_tiles, out_state.numpy(), out_tile.numpy(), code.numpy())
        return out_state, out_tile, code

    def __call__(self, state: torch.Tensor, tile: torch.Tensor, goal: torch.Tensor) -> StepResult:
        out_state, out_tile, code = self.codes(state, tile, goal)
        return StepResult(out_state, out_tile, code == 2, code == 3, code == 1)


class AlgorithmOne:
    """The batched step of Algorithm 1 (``abstract.qlearning._Run``) after the option step, on the compiled path: the
    same tables updated in place and the same results, bit for bit, as its torch path (``abstract.steps.TorchSteps``).
    """

    def __init__(self, step: FusedStep, partition, completion: torch.Tensor, counts: torch.Tensor, learner):
        self.step = step
        self.true_rows, self.v_true = step.true_tables()
        self.partition = np.array([partition.n_u, partition.n_h, partition.n_v], dtype=np.float64)
        self.n_cells = partition.n_cells
        self.completion, self.counts = completion.view(-1).numpy(), counts.numpy()
        self.sums = np.zeros(counts.numel(), dtype=np.float32)
        self.hits = np.zeros(counts.numel(), dtype=np.float32)
        self.failure_cost, self.alpha = np.float32(learner.failure_cost), np.float32(learner.alpha)
        self.lap_step_limit = learner.lap_step_limit
        self.step_limit, self.stuck_slack = np.float32(learner.option_step_limit), np.float32(learner.stuck_slack)

    def after_step(self, cars, code: torch.Tensor, new_state: torch.Tensor, new_tile: torch.Tensor):
        """``(failed (N,), going (M,), new cells (M,), scores (M, G), true costs (M, G), (finished, failed, ended)
        counts)``; the cars' ages and the completion values and counts updated in place."""
        n_goals = self.v_true.shape[1]
        going = (code == 1).nonzero().flatten()
        m = len(going)
        failed = torch.empty(len(code), dtype=torch.bool)
        new_cell = torch.empty(m, dtype=torch.long)
        costs = torch.empty(m, n_goals, dtype=torch.float32)
        scores = torch.empty(m, n_goals, dtype=torch.float32)
        target = torch.empty(m, dtype=torch.float32)
        st = self.step
        set_threads()
        kernels.entering(new_state.numpy(), new_tile.numpy(), cars.tile.numpy(), going.numpy(), st.poses, st.turn,
                         self.partition, *st.locator, self.true_rows, self.v_true, self.completion, self.counts,
                         self.n_cells, new_cell.numpy(), costs.numpy(), scores.numpy(), target.numpy())
        counts = kernels.update_completion(
            code.numpy(), cars.tile.numpy(), cars.cell.numpy(), cars.goal.numpy(), cars.limit.numpy(),
            cars.option_age.numpy(), cars.lap_age.numpy(), self.lap_step_limit, target.numpy(), self.n_cells, n_goals,
            self.completion, self.counts, self.failure_cost, self.alpha, self.sums, self.hits,
            np.empty(len(code), dtype=np.int64), failed.numpy())
        return failed, going, new_cell, scores, costs, counts

    def choose(self, scores: torch.Tensor, costs: torch.Tensor, explore: torch.Tensor, pick: torch.Tensor
               ) -> torch.Tensor:
        set_threads()
        goal = torch.empty(len(scores), dtype=torch.long)
        kernels.choose_options(scores.contiguous().numpy(), costs.contiguous().numpy(), explore.numpy(), pick.numpy(),
                               self.step_limit, goal.numpy())
        return goal

    def record_entries(self, buffers, state: torch.Tensor, tile: torch.Tensor, cell: torch.Tensor,
                       costs: torch.Tensor) -> None:
        """``EntryBuffers.record`` (``abstract.qlearning``): in place on ``buffers``."""
        n_goals = buffers.n_goals
        kernels.record_entries(buffers.state.view(-1, 4).numpy(), buffers.costs.view(-1, n_goals).numpy(),
                               buffers.filled.view(-1).numpy(), state.contiguous().numpy(), tile.contiguous().numpy(),
                               cell.contiguous().numpy(), costs.contiguous().numpy(), buffers.n_cells, buffers.size)

    def sample_entries(self, buffers, low: int, draw: torch.Tensor, at_start: torch.Tensor, start_state: torch.Tensor,
                       start_costs: torch.Tensor):
        """``(state (m, 4), tile (m,), cell (m,), costs (m, G))``: ``sample_entries``."""
        m, n_goals = len(draw), buffers.n_goals
        state, costs = torch.empty(m, 4, dtype=torch.float64), torch.empty(m, n_goals, dtype=torch.float32)
        tile, cell = torch.empty(m, dtype=torch.long), torch.empty(m, dtype=torch.long)
        kernels.sample_entries(buffers.filled.view(-1).numpy(), buffers.state.view(-1, 4).numpy(),
                               buffers.costs.view(-1, n_goals).numpy(), low, draw.numpy(), at_start.numpy(),
                               start_state.contiguous().numpy(), start_costs.contiguous().numpy(), buffers.n_cells,
                               buffers.size, state.numpy(), tile.numpy(), cell.numpy(), costs.numpy())
        return state, tile, cell, costs

    def assign_going(self, cars, going: torch.Tensor, new_cell: torch.Tensor, goal: torch.Tensor,
                     limit: torch.Tensor) -> None:
        kernels.assign_going(going.numpy(), new_cell.numpy(), goal.numpy(), limit.numpy(), cars.cell.numpy(),
                             cars.goal.numpy(), cars.limit.numpy(), cars.option_age.numpy())

    def assign_restart(self, cars, again: torch.Tensor, fresh) -> None:
        kernels.assign_restart(again.numpy(), fresh.state.contiguous().numpy(), fresh.tile.contiguous().numpy(),
                               fresh.cell.contiguous().numpy(), fresh.goal.numpy(), fresh.limit.numpy(),
                               cars.state.numpy(), cars.tile.numpy(), cars.cell.numpy(), cars.goal.numpy(),
                               cars.limit.numpy(), cars.option_age.numpy(), cars.lap_age.numpy())

    def limits(self, costs: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        out = torch.empty(len(goal), dtype=torch.long)
        kernels.option_limits(costs.contiguous().numpy(), goal.numpy(), self.step_limit, self.stuck_slack, out.numpy())
        return out


__all__ = ["AlgorithmOne", "FusedStep", "available", "disabled", "warm_up"]