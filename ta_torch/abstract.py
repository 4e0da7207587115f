"""The abstract MDP over (tile, entry goal cell) and its learners (SPEC section 5, the paper's Algorithm 1).

Glossary:
    k, c   := abstract state: the tile a car is in and the goal cell it entered through (tile 0: cell 0)
    g      := abstract action: option g of tile k's type
    V_g(s) := option g's true cost (steps to terminate) at the car's entry state s, interpolated
    C      := completion values ``(K, n_cells, G)``: expected cost to the finish after option g completes

A car entering tile k picks ``argmin_g V_g(f_k(s)) + C(k, c, g)``. When option g ends in ``(k + 1, c')`` at
``s'``: ``C(k, c, g) <- (1 - alpha) C + alpha * min_g' [V_g'(f_{k+1}(s')) + C(k + 1, c', g')]`` with
``C = 0`` past the finish. An option cut off at the step limit records ``failure_cost`` for the entry and
option that chose it. Cars sharing one ``(k, c, g)`` in a batch are **averaged** (``index_add_`` of targets
and counts) before the update, so the reduction is explicit.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch

from ta_torch.frames import TrackFrames
from ta_torch.learners.base import check_rates
from ta_torch.options import OptionExecutor, OptionLibrary
from ta_torch.sim import TrackSim
from ta_torch.track import Track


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


def _average_update_(completion: torch.Tensor, entry: torch.Tensor, target: torch.Tensor, alpha: float) -> None:
    """``C[e] += alpha * (mean of targets at e - C[e])`` for the flat entries ``e`` hit in this batch."""
    flat = completion.view(-1)
    sums = torch.zeros_like(flat).index_add_(0, entry, target)
    counts = torch.zeros_like(flat).index_add_(0, entry, torch.ones_like(target))
    hit = counts > 0
    flat[hit] += alpha * (sums[hit] / counts[hit] - flat[hit])


class AbstractError(ValueError):
    """An abstract learner setting that cannot run; the message names the key and what is accepted."""


def _check_settings(learner, counts: tuple[str, ...]) -> None:
    """Refuse step limits and counts below one and failure costs that are not positive."""
    for key in counts:
        value = getattr(learner, key)
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise AbstractError(f"abstract.{key} must be an integer >= 1; got {value!r}")
    if not (isinstance(learner.failure_cost, (int, float)) and 0 < learner.failure_cost < float("inf")):
        raise AbstractError(f"abstract.failure_cost must be a positive finite cost (steps); got {learner.failure_cost!r}")


@dataclass
class AbstractQLearning:
    """Algorithm 1 with ``n_cars`` cars lapping at once, epsilon-greedy over options.

    Attributes:
        n_cars: cars driving laps at once.
        n_steps: batched low-level steps of the whole stage.
        alpha: step size of the completion update.
        epsilon_start, epsilon_end: option exploration, decayed linearly.
        option_step_limit: an option still running after this many steps is cut off and fails.
        lap_step_limit: a lap longer than this restarts (its last option fails).
        failure_cost: cost recorded for a failed option.
        seed: seed of the stage's ``torch.Generator``.
    """

    n_cars: int = 2048
    n_steps: int = 1500
    alpha: float = 0.3
    epsilon_start: float = 0.3
    epsilon_end: float = 0.0
    option_step_limit: int = 100
    lap_step_limit: int = 2000
    failure_cost: float = 1000.0
    seed: int = 0

    def __post_init__(self):
        _check_settings(self, ("n_cars", "n_steps", "option_step_limit", "lap_step_limit"))
        check_rates("abstract", self, AbstractError)

    def describe(self) -> dict:
        return {"name": "qlearning", **{k: v for k, v in self.__dict__.items() if k != "stats"}}

    def learn(self, track: Track, library: OptionLibrary, log=lambda *a: None) -> AbstractPolicy:
        gen = torch.Generator().manual_seed(self.seed)
        frames = TrackFrames(track)
        executor = OptionExecutor(library, frames)
        n_cells, n_goals, n_tiles = library.partition.n_cells, library.n_goals, track.n_tiles
        completion = torch.zeros(n_tiles, n_cells, n_goals, dtype=torch.float32)
        policy = AbstractPolicy(completion, executor)
        sim = TrackSim(track)
        n = self.n_cars
        state, tile = sim.start(n)
        cell = torch.zeros(n, dtype=torch.long)
        goal = torch.zeros(n, dtype=torch.long)
        option_age = torch.zeros(n, dtype=torch.long)
        lap_age = torch.zeros(n, dtype=torch.long)
        deciding = torch.ones(n, dtype=torch.bool)
        t0, laps, fails = time.perf_counter(), 0, 0
        for step in range(self.n_steps):
            epsilon = self.epsilon_start + (self.epsilon_end - self.epsilon_start) * step / max(self.n_steps - 1, 1)
            if bool(deciding.any()):
                idx = deciding.nonzero().flatten()
                greedy = policy.scores(state[idx], tile[idx], cell[idx]).argmin(1)
                random = torch.randint(0, n_goals, (len(idx),), generator=gen)
                explore = torch.rand(len(idx), generator=gen) < epsilon
                goal[idx] = torch.where(explore, random, greedy)
                option_age[idx] = 0
            action = executor.act(state, tile, goal)
            out = sim.step(state, tile, action)
            option_age += 1
            lap_age += 1
            ended = out.advanced | out.finished
            failed = ~ended & ((option_age >= self.option_step_limit) | (lap_age >= self.lap_step_limit))
            update = ended | failed
            if bool(update.any()):
                idx = update.nonzero().flatten()
                new_cell = executor.exit_cell(out.state[idx], tile[idx])
                safe_tile = out.tile[idx].clamp(max=n_tiles - 1)
                onward = policy.entry_value(out.state[idx], safe_tile, new_cell)
                target = torch.where(out.finished[idx], 0.0, onward)
                target = torch.where(failed[idx], self.failure_cost, target)
                entry = (tile[idx] * n_cells + cell[idx]) * n_goals + goal[idx]
                _average_update_(completion, entry, target, self.alpha)
                cell = cell.clone()
                cell[idx] = new_cell
            restart = out.finished | failed
            laps += int(out.finished.sum())
            fails += int(failed.sum())
            state, tile = out.state, out.tile
            if bool(restart.any()):
                fresh_state, fresh_tile = sim.start(int(restart.sum()))
                state, tile = state.clone(), tile.clone()
                state[restart], tile[restart] = fresh_state, fresh_tile
                cell[restart] = 0
                lap_age[restart] = 0
            deciding = ended | failed
            if (step + 1) % 100 == 0:
                log("laps", laps, step + 1)
                log("failed_options", fails, step + 1)
                log("epsilon", epsilon, step + 1)
                log("car_steps_per_s", (step + 1) * n / (time.perf_counter() - t0), step + 1)
        self.stats = {"laps": laps, "failed_options": fails, "car_steps": self.n_steps * n}
        return policy


def run_options(sim: TrackSim, executor: OptionExecutor, state: torch.Tensor, tile: torch.Tensor,
                goal: torch.Tensor, step_limit: torch.Tensor | int):
    """Run option ``goal`` from each car until it leaves its tile, finishes, or is cut off (a loop over time).

    Args:
        step_limit: ``(N,)`` or one number: a car still in its option after this many steps is cut off
            (0: not run at all).
    Returns:
        ``(state, tile, finished, failed, steps)``, each batched over the N cars.
    """
    n = state.shape[0]
    limit = torch.as_tensor(step_limit).expand(n)
    finished = torch.zeros(n, dtype=torch.bool)
    steps = torch.zeros(n, dtype=torch.long)
    state, tile = state.clone(), tile.clone()
    idx = (limit > 0).nonzero().flatten()
    active = limit > 0
    for _ in range(int(limit.max()) if n else 0):
        if len(idx) == 0:
            break
        s, k = state.index_select(0, idx), tile.index_select(0, idx)
        out = sim.step(s, k, executor.act(s, k, goal.index_select(0, idx)))
        state[idx], tile[idx] = out.state, out.tile
        steps[idx] += 1
        finished[idx] = out.finished
        done = out.advanced | out.finished
        active[idx] = ~done
        keep = ~done & (steps[idx] < limit[idx])
        idx = idx[keep]
    return state, tile, finished, active, steps


class HRLController:
    """Greedy hierarchical execution: pick an option at each tile entry, follow it until the tile changes.

    An option still running after ``option_step_limit`` steps in its tile is cut off as failed (SPEC 4): the car
    then picks again from where it is, among the options of that tile that have not failed it yet.
    """

    def __init__(self, policy: AbstractPolicy, option_step_limit: int = 100):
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
