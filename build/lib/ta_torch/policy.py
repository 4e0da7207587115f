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

import torch

from ta_torch.options import OptionExecutor


@dataclass
class AbstractPolicy:
    """Completion values of a track and the executor of the options they choose among."""

    completion: torch.Tensor  # (K, n_cells, G)
    executor: OptionExecutor

    def scores(self, state: torch.Tensor, tile: torch.Tensor, cell: torch.Tensor) -> torch.Tensor:
        """``V_g(f_k(s)) + C(k, c, g)`` of every option for cars entering ``tile`` through ``cell``, ``(N, G)``."""
        return self.executor.true_costs(state, tile) + self.completion[tile, cell]

    def entry_value(self, state: torch.Tensor, tile: torch.Tensor, cell: torch.Tensor) -> torch.Tensor:
        """``min_g V_g(f_k(s)) + C(k, c, g)``, ``(N,)``."""
        return self.scores(state, tile, cell).amin(1)


class HRLController:
    """Greedy hierarchical execution: pick an option at each tile entry, follow it until the tile changes.

    An option still running after ``option_step_limit`` steps in its tile is cut off as failed (SPEC 4): the car
    then picks again from where it is, among the options of that tile that have not failed it yet.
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
            scores = self.policy.scores(state, tile, self.cell)
            chosen = scores.masked_fill(self.failed, float("inf")).argmin(1)
            self.goal = torch.where(decide, chosen, self.goal)
            self.age = torch.where(decide, 0, self.age)
            self.goals.append(int(self.goal[0]))
        self.tile = tile.clone()
        self.age = self.age + 1
        return self.executor.act(state, tile, self.goal)
