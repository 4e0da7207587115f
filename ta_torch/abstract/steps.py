"""Algorithm 1's batched steps (``abstract.qlearning._Run``) on one of two paths, chosen once per run
(``make_steps``): ``CompiledSteps``, the compiled path (numba: ``ta_torch.fused.AlgorithmOne``), where the option
executor has a compiled step (``executor.fused``), else ``TorchSteps``, the same steps in tensor operations.

Both give the same tables, the same random draws in the same order and the same results, bit for bit
(``tests/test_fused.py``); the learner's loop calls ``steps.<op>`` and never asks which path it is on.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import torch

from ta_torch.fused import AlgorithmOne
from ta_torch.sim import StepResult

Starts = tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]  # (state (m, 4), tile, cell, true costs (m, G))


@dataclass
class Cars:
    """A batch of cars, each in an option: states ``(n, 4)``, and ``(n,)`` tiles, entry cells, options, option
    step limits and the steps taken in the current option and since the car's restart."""

    state: torch.Tensor
    tile: torch.Tensor
    cell: torch.Tensor
    goal: torch.Tensor
    limit: torch.Tensor
    option_age: torch.Tensor
    lap_age: torch.Tensor

    def take(self, idx: torch.Tensor) -> Cars:
        return Cars(*(getattr(self, f).index_select(0, idx) for f in self.__dataclass_fields__))


def update_means_(values: torch.Tensor, counts: torch.Tensor, entry: torch.Tensor, target: torch.Tensor,
                  alpha: float) -> None:
    """One batched Algorithm 1 update, in place, over flat tables ``values, counts (E,)``.

    The cars' ``target (N,)`` at entries ``entry (N,)`` (repeated entries allowed) are reduced per distinct entry
    to their mean ``m`` and number ``h``; the entry moves by ``max(alpha, h / (n + h)) * (m - value)`` where ``n`` is
    its earlier count: the exact running mean while ``1 / n`` exceeds ``alpha``.
    """
    unique, inverse = torch.unique(entry, return_inverse=True)
    hits = torch.zeros(len(unique), dtype=values.dtype).index_add_(0, inverse, torch.ones_like(target))
    mean = torch.zeros(len(unique), dtype=values.dtype).index_add_(0, inverse, target) / hits
    before = counts.index_select(0, unique)
    step = torch.clamp(hits / (before + hits), min=alpha)
    old = values.index_select(0, unique)
    values.index_copy_(0, unique, old + step * (mean - old))  # distinct indices: a plain write
    counts.index_copy_(0, unique, before + hits)


def option_scores(executor, completion: torch.Tensor, state: torch.Tensor, tile: torch.Tensor, cell: torch.Tensor,
                  costs: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """``V_g(s) + C(k, c, g)`` and ``V_g(s)`` of every option for cars at ``state`` entering ``tile`` through
    ``cell``, each ``(M, G)`` (``completion (K, n_cells, G)``; ``costs``: the true costs ``V_g(s)`` where known
    already)."""
    if costs is None:
        costs = executor.true_costs(state, tile)
    n_cells, n_goals = completion.shape[1:]
    return costs + completion.view(-1, n_goals).index_select(0, tile * n_cells + cell), costs


class Steps(Protocol):
    """The batched steps of one run of Algorithm 1 on its completion values ``(K, n_cells, G)`` and visit counts
    ``(K * n_cells * G,)``, which they update in place.

    Attributes:
        fused: the compiled batched step (``fused.AlgorithmOne``) on the compiled path; None on the torch path.
    """

    fused: AlgorithmOne | None

    def step(self, cars: Cars) -> tuple[StepResult, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor,
                                         torch.Tensor, tuple[int, int, int]]:
        """One batched step of ``cars`` (their option and lap ages updated in place), and the completion update of
        the options that ended: ``(result, failed (N,), going (M,), their new cells (M,), scores (M, G), true costs
        (M, G), (finished, failed, ended) counts)``."""

    def choose(self, scores: torch.Tensor, costs: torch.Tensor, explore: torch.Tensor, pick: torch.Tensor
               ) -> torch.Tensor:
        """Options ``(M,)``: the first least score; exploring car ``explore[e]`` takes the ``floor(pick[e] n)``-th
        of its ``n`` options that can finish in time (option 0 where there is none)."""

    def limits(self, costs: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """The step at which option ``goal`` is cut off: ``stuck_slack`` steps after its true cost, at most the
        option step limit."""

    def record_entries(self, buffers, state: torch.Tensor, tile: torch.Tensor, cell: torch.Tensor,
                       costs: torch.Tensor) -> None:
        """``EntryBuffers.record``."""

    def sample_entries(self, buffers, low: int, m: int, gen: torch.Generator,
                       at_start: Callable[[int], Starts]) -> Starts:
        """``m`` restarts: at the start (``at_start(m)``) with probability ``start_share``, else at a recorded
        entry of tiles ``>= low`` (``EntryBuffers.sample``); one draw of each kind per car."""

    def assign_going(self, cars: Cars, going: torch.Tensor, new_cell: torch.Tensor, goal: torch.Tensor,
                     limit: torch.Tensor) -> None:
        """The cars entering their next tile (``going``, distinct) take their cells, options and limits there."""

    def assign_restart(self, cars: Cars, again: torch.Tensor, fresh: Cars) -> None:
        """The cars that finished or failed (``again``, distinct) take the restarted cars ``fresh``."""


class TorchSteps:
    """``Steps`` in tensor operations."""

    fused = None

    def __init__(self, executor, completion: torch.Tensor, counts: torch.Tensor, learner):
        self.executor, self.completion, self.counts, self.learner = executor, completion, counts, learner

    def step(self, cars: Cars):
        lrn, (_, n_cells, n_goals) = self.learner, self.completion.shape
        ex = self.executor
        out = ex.step(cars.state, cars.tile, cars.goal)
        cars.option_age += 1
        cars.lap_age += 1
        failed = ~(out.advanced | out.finished) & ((cars.option_age >= cars.limit) |
                                                   (cars.lap_age >= lrn.lap_step_limit))
        ended = (out.advanced | out.finished | failed).nonzero().flatten()
        going = out.advanced.nonzero().flatten()
        entered = out.state.index_select(0, going)
        new_cell = ex.exit_cell(entered, cars.tile.index_select(0, going))
        next_tile = out.tile.index_select(0, going)
        scores, costs = option_scores(ex, self.completion, entered, next_tile, new_cell)
        if len(ended):
            known = self.counts.view(-1, n_goals).index_select(0, next_tile * n_cells + new_cell) > 0
            target = torch.zeros(len(cars.tile), dtype=torch.float32)
            target[going] = scores.masked_fill(~known, float("inf")).amin(1)
            target = torch.where(failed, lrn.failure_cost, target).index_select(0, ended)
            informed = torch.isfinite(target)
            entry = (cars.tile.index_select(0, ended) * n_cells + cars.cell.index_select(0, ended)) * n_goals
            entry = entry + cars.goal.index_select(0, ended)
            update_means_(self.completion.view(-1), self.counts, entry[informed], target[informed], lrn.alpha)
        counts = int(out.finished.sum()), int(failed.sum()), len(ended)
        return out, failed, going, new_cell, scores, costs, counts

    def choose(self, scores, costs, explore, pick):
        goal = scores.min(1).indices  # argmin's first minimum, faster
        if len(explore):
            allowed = costs.index_select(0, explore) < self.learner.option_step_limit
            rank = (pick.double() * allowed.sum(1)).floor().long()  # float64: below n for every u < 1
            nth = allowed & (allowed.cumsum(1) - 1 == rank[:, None])
            goal.index_copy_(0, explore, nth.to(torch.uint8).argmax(1))  # distinct cars; none allowed: option 0
        return goal

    def limits(self, costs, goal):
        lrn = self.learner
        expected = costs.gather(1, goal[:, None])[:, 0].clamp(max=lrn.option_step_limit)
        return (expected.ceil() + lrn.stuck_slack).clamp(max=lrn.option_step_limit).long()

    def record_entries(self, buffers, state, tile, cell, costs):
        buffers.record(state, tile, cell, costs)

    def sample_entries(self, buffers, low, m, gen, at_start):
        fresh = at_start(m)
        recorded = buffers.sample(m, gen, low)
        start = torch.rand(m, generator=gen) < self.learner.start_share
        return (torch.where(start[:, None], fresh[0], recorded[0]),
                *(torch.where(start, a, b) for a, b in zip(fresh[1:3], recorded[1:3])),
                torch.where(start[:, None], fresh[3], recorded[3]))

    def assign_going(self, cars, going, new_cell, goal, limit):
        cars.cell[going], cars.goal[going] = new_cell, goal
        cars.limit[going], cars.option_age[going] = limit, 0

    def assign_restart(self, cars, again, fresh):
        cars.state = cars.state.clone()
        for name in fresh.__dataclass_fields__:
            getattr(cars, name)[again] = getattr(fresh, name)


class CompiledSteps:
    """``Steps`` on the compiled path (numba): the executor's compiled step (``executor.fused``) and the rest of the
    step in ``fused.AlgorithmOne``; the random draws stay torch's, the same ones in the same order as ``TorchSteps``."""

    def __init__(self, executor, partition, completion: torch.Tensor, counts: torch.Tensor, learner):
        self.executor, self.learner = executor, learner
        self.fused = AlgorithmOne(executor.fused, partition, completion, counts, learner)

    def step(self, cars: Cars):
        state, tile, code = self.executor.fused.codes(cars.state, cars.tile, cars.goal)
        failed, going, new_cell, scores, costs, counts = self.fused.after_step(cars, code, state, tile)
        return StepResult(state, tile, code == 2, code == 3, code == 1), failed, going, new_cell, scores, costs, counts

    def choose(self, scores, costs, explore, pick):
        return self.fused.choose(scores, costs, explore, pick)

    def limits(self, costs, goal):
        return self.fused.limits(costs, goal)

    def record_entries(self, buffers, state, tile, cell, costs):
        self.fused.record_entries(buffers, state, tile, cell, costs)

    def sample_entries(self, buffers, low, m, gen, at_start):
        draw = torch.randint(0, buffers.in_use(low), (m,), generator=gen)  # EntryBuffers.sample's draw
        start = torch.rand(m, generator=gen) < self.learner.start_share
        state, _, _, costs = at_start(1)
        return self.fused.sample_entries(buffers, low, draw, start, state[0], costs[0])

    def assign_going(self, cars, going, new_cell, goal, limit):
        self.fused.assign_going(cars, going, new_cell, goal, limit)

    def assign_restart(self, cars, again, fresh):
        self.fused.assign_restart(cars, again, fresh)


def make_steps(executor, partition, completion: torch.Tensor, counts: torch.Tensor, learner) -> Steps:
    """The one switch between the two paths: the compiled path where the executor has a compiled step
    (``executor.fused``: None without numba, under ``fused.disabled()`` or ``TA_TORCH_FUSED=0``, and for a library
    or track the compiled step does not read, e.g. options of action costs or a track of one tile type)."""
    if executor.fused is not None:
        return CompiledSteps(executor, partition, completion, counts, learner)
    return TorchSteps(executor, completion, counts, learner)


__all__ = ["Cars", "CompiledSteps", "Steps", "TorchSteps", "make_steps", "option_scores", "update_means_"]
