"""The hierarchical policy over (tile, entry goal cell) and its greedy controller (SPEC section 5).

Glossary:
    k, c   := abstract state: the tile a car is in and the goal cell it entered through (tile 0: cell 0)
    g      := abstract action: option g of tile k's type
    V_g(s) := option g's true cost (steps to terminate) at the car's entry state s, interpolated
    C      := completion values ``(K, n_cells, G)``: expected cost to the finish after option g completes

A car entering tile k picks ``argmin_g V_g(f_k(s)) + C(k, c, g)`` (``AbstractPolicy.scores``); the abstract
learners (``ta_torch.abstract``) estimate ``C``, the controller drives with it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch

from ta_torch.options import OptionExecutor


@dataclass
class AbstractPolicy:
    """Completion values of a track and the executor of the options they choose among."""

    completion: torch.Tensor  # (K, n_cells, G)
    executor: OptionExecutor

    def parts(self, state: torch.Tensor, tile: torch.Tensor, cell: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(V_g(f_k(s)), C(k, c, g))`` of every option for cars entering ``tile`` through ``cell``, each ``(N, G)``."""
        return self.executor.true_costs(state, tile), self.completion[tile, cell]

    def scores(self, state: torch.Tensor, tile: torch.Tensor, cell: torch.Tensor) -> torch.Tensor:
        """``V_g(f_k(s)) + C(k, c, g)`` of every option for cars entering ``tile`` through ``cell``, ``(N, G)``."""
        cost, completion = self.parts(state, tile, cell)
        return cost + completion

    def entry_value(self, state: torch.Tensor, tile: torch.Tensor, cell: torch.Tensor) -> torch.Tensor:
        """``min_g V_g(f_k(s)) + C(k, c, g)``, ``(N,)``."""
        return self.scores(state, tile, cell).amin(1)


class Decisions(NamedTuple):
    """The controller's option choices, one row per decision, in time order within each car; each field ``(D,)``.

    Attributes:
        car: the car that decided.
        step: the car's step when it decided (0: the start state).
        tile, cell: the abstract state ``(k, c)``.
        option: the option chosen, ``g``.
        predicted_steps: its true cost ``V_g(f_k(s))`` at the state it was chosen in.
        predicted_completion: ``C(k, c, g)``, the predicted cost from its end to the finish.
        steps: the steps it then took, to the next decision of the car (or to the controller's last step).
        cut_off: it was cut off at the step limit (the car's next decision was a re-decision in the same tile).
        redecided: this decision followed a cut-off (same tile, same cell).
    """

    car: torch.Tensor
    step: torch.Tensor
    tile: torch.Tensor
    cell: torch.Tensor
    option: torch.Tensor
    predicted_steps: torch.Tensor
    predicted_completion: torch.Tensor
    steps: torch.Tensor
    cut_off: torch.Tensor
    redecided: torch.Tensor

    def to_json(self) -> dict:
        """Columns as lists (results.json: ``hrl.decisions``); the floats rounded to 1e-4 steps."""
        out = {}
        for name, column in self._asdict().items():
            values = column.tolist()
            out[name] = [round(v, 4) for v in values] if column.is_floating_point() else values
        return out


class HRLController:
    """Greedy hierarchical execution: pick an option at each tile entry, follow it until the tile changes.

    An option still running after ``option_step_limit`` steps in its tile is cut off as failed (SPEC 4): the car
    then picks again from where it is, among the options of that tile that have not failed it yet.

    Every decision is recorded (one batched append per step that has any, read back by ``decisions()``): the tile,
    cell, option, its predicted cost and completion, and afterwards the steps it took.
    """

    def __init__(self, policy: AbstractPolicy, option_step_limit: int):
        self.policy = policy
        self.executor = policy.executor
        self.option_step_limit = option_step_limit

    def reset(self, state: torch.Tensor, tile: torch.Tensor) -> None:
        self.tile = torch.full_like(tile, -1)
        self.goal = torch.zeros_like(tile)
        self.cell = torch.zeros_like(tile)
        self.age = torch.zeros_like(tile)
        self.failed = torch.zeros(len(tile), self.policy.completion.shape[2], dtype=torch.bool)
        self.goals: list[int] = []
        self.cutoffs = 0
        self.t = 0  # act() calls since reset: every car's step
        self._records: list[tuple[torch.Tensor, ...]] = []

    def act(self, state: torch.Tensor, tile: torch.Tensor) -> torch.Tensor:
        entering = tile != self.tile
        stuck = ~entering & (self.age >= self.option_step_limit)
        if bool(entering.any()):
            left = (tile - 1).clamp(min=0)
            self.cell = torch.where(entering, torch.where(tile > 0, self.executor.exit_cell(state, left), 0), self.cell)
            self.failed[entering] = False
        if bool(stuck.any()):
            self.failed[stuck, self.goal[stuck]] = True
            self.failed[self.failed.all(1)] = False  # every option failed here: let them all try again
            self.cutoffs += int(stuck.sum())
        decide = entering | stuck
        if bool(decide.any()):
            cost, completion = self.policy.parts(state, tile, self.cell)
            scores = cost + completion  # AbstractPolicy.scores, its parts kept for the record
            chosen = scores.masked_fill(self.failed, float("inf")).argmin(1)
            self.goal = torch.where(decide, chosen, self.goal)
            self.age = torch.where(decide, 0, self.age)
            self.goals.append(int(self.goal[0]))
            self._record(decide.nonzero().flatten(), tile, cost, completion, stuck)
        self.tile = tile.clone()
        self.age = self.age + 1
        self.t += 1
        return self.executor.act(state, tile, self.goal)

    def _record(self, car: torch.Tensor, tile: torch.Tensor, cost: torch.Tensor, completion: torch.Tensor,
                stuck: torch.Tensor) -> None:
        goal = self.goal.index_select(0, car)[:, None]
        self._records.append((car, torch.full_like(car, self.t), tile.index_select(0, car),
                              self.cell.index_select(0, car), goal[:, 0], cost.index_select(0, car).gather(1, goal)[:, 0],
                              completion.index_select(0, car).gather(1, goal)[:, 0], stuck.index_select(0, car)))

    def decisions(self) -> Decisions:
        """Every decision since ``reset``, grouped by car and in time order within each (``Decisions``)."""
        if not self._records:
            empty = torch.zeros(0, dtype=torch.long)
            return Decisions(empty, empty, empty, empty, empty, empty.float(), empty.float(), empty,
                             empty.bool(), empty.bool())
        car, step, tile, cell, option, cost, completion, redecided = (torch.cat(c) for c in zip(*self._records))
        order = torch.sort(car, stable=True).indices  # records are appended in time order: stable keeps it per car
        car, step, tile, cell, option, cost, completion, redecided = (
            c[order] for c in (car, step, tile, cell, option, cost, completion, redecided))
        same_car_next = torch.cat([car[1:] == car[:-1], torch.zeros(1, dtype=torch.bool)])
        next_step = torch.cat([step[1:], step.new_full((1,), self.t)])
        steps = torch.where(same_car_next, next_step, self.t) - step
        cut_off = same_car_next & torch.cat([redecided[1:], redecided.new_zeros(1)])
        return Decisions(car, step, tile, cell, option, cost, completion, steps, cut_off, redecided)
