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
from ta_torch.options import OptionExecutor, OptionLibrary
from ta_torch.sim import TrackSim
from ta_torch.track import Track


@dataclass
class AbstractPolicy:
    """Completion values of a track and the executor of the options they choose among."""

    completion: torch.Tensor  # (K, n_cells, G)
    executor: OptionExecutor

    def choose(self, state: torch.Tensor, tile: torch.Tensor, cell: torch.Tensor) -> torch.Tensor:
        """Greedy options ``(N,)`` for cars entering ``tile`` through ``cell`` at ``state``."""
        return (self.executor.true_costs(state, tile) + self.completion[tile, cell]).argmin(1)

    def entry_value(self, state: torch.Tensor, tile: torch.Tensor, cell: torch.Tensor) -> torch.Tensor:
        """``min_g V_g(f_k(s)) + C(k, c, g)``, ``(N,)``."""
        return (self.executor.true_costs(state, tile) + self.completion[tile, cell]).amin(1)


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
        if not 0 < self.alpha <= 1:
            raise AbstractError(f"abstract.alpha must be in (0, 1]; got {self.alpha}")
        for key in ("epsilon_start", "epsilon_end"):
            if not 0 <= getattr(self, key) <= 1:
                raise AbstractError(f"abstract.{key} must be in [0, 1]; got {getattr(self, key)}")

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
                scores = executor.true_costs(state[idx], tile[idx]) + completion[tile[idx], cell[idx]]
                greedy = scores.argmin(1)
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
                log("abstract/laps", laps, step + 1)
                log("abstract/failed_options", fails, step + 1)
                log("abstract/epsilon", epsilon, step + 1)
                log("perf/abstract_car_steps_per_s", (step + 1) * n / (time.perf_counter() - t0), step + 1)
        self.stats = {"laps": laps, "failed_options": fails, "car_steps": self.n_steps * n}
        return policy


def run_options(sim: TrackSim, executor: OptionExecutor, state: torch.Tensor, tile: torch.Tensor,
                goal: torch.Tensor, step_limit: int, skip: torch.Tensor | None = None):
    """Run option ``goal`` from each car until it leaves its tile, finishes, or is cut off (a loop over time).

    ``skip (N,)`` marks cars not to run (they count as cut off). Returns ``(state, tile, finished, failed,
    steps)``, each batched over the N cars.
    """
    n = state.shape[0]
    finished = torch.zeros(n, dtype=torch.bool)
    active = torch.ones(n, dtype=torch.bool) if skip is None else ~skip
    steps = torch.zeros(n, dtype=torch.long)
    state, tile = state.clone(), tile.clone()
    idx = active.nonzero().flatten()
    for _ in range(step_limit):
        if len(idx) == 0:
            break
        s, k = state.index_select(0, idx), tile.index_select(0, idx)
        out = sim.step(s, k, executor.act(s, k, goal.index_select(0, idx)))
        state[idx], tile[idx] = out.state, out.tile
        steps[idx] += 1
        finished[idx] = out.finished
        done = out.advanced | out.finished
        active[idx] = ~done
        idx = idx[~done]
    return state, tile, finished, active, steps


@dataclass
class AbstractDP:
    """Dynamic programming on an abstract model estimated by running the options.

    Forward, tile by tile from the start: every option is run from up to ``samples_per_cell`` entry states
    of each goal cell reached so far (the first tile: the start state), which gives the next tile's entry
    states. Backward, from the finish: ``C(k, c, g)`` is the mean over the samples of cell ``c`` of
    ``min_g' V_g'(f_{k+1}(s')) + C(k + 1, c', g')`` at each outcome ``(c', s')`` of ``g`` (0 past the finish,
    ``failure_cost`` when the option is cut off). A track's tiles only lead forward, so one backward pass
    solves the model exactly. Cells no sample reached take the mean of their tile's sampled cells.

    Attributes:
        samples_per_cell: entry states kept per (tile, cell) for the model.
        option_step_limit: an option still running after this many steps is cut off and fails.
        failure_cost: cost recorded for a failed option.
        seed: seed of the sample selection.
    """

    samples_per_cell: int = 2
    option_step_limit: int = 100
    failure_cost: float = 1000.0
    seed: int = 0

    def __post_init__(self):
        _check_settings(self, ("samples_per_cell", "option_step_limit"))

    def describe(self) -> dict:
        return {"name": "dp", **{k: v for k, v in self.__dict__.items() if k != "stats"}}

    def _keep(self, cell: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        """Indices of at most ``samples_per_cell`` random samples of each cell."""
        order = torch.randperm(len(cell), generator=gen)
        cell_sorted, perm = torch.sort(cell[order], stable=True)
        first = torch.searchsorted(cell_sorted, cell_sorted, side="left")
        rank = torch.arange(len(cell)) - first
        return order[perm[rank < self.samples_per_cell]]

    def learn(self, track: Track, library: OptionLibrary, log=lambda *a: None) -> AbstractPolicy:
        gen = torch.Generator().manual_seed(self.seed)
        frames = TrackFrames(track)
        executor = OptionExecutor(library, frames)
        sim = TrackSim(track)
        n_cells, n_goals, n_tiles = library.partition.n_cells, library.n_goals, track.n_tiles
        completion = torch.zeros(n_tiles, n_cells, n_goals, dtype=torch.float32)
        policy = AbstractPolicy(completion, executor)
        state, tile = sim.start(1)
        cell = torch.zeros(1, dtype=torch.long)
        model, car_steps = [], 0
        for k in range(n_tiles):  # forward: a loop over tiles, batched over samples x options
            n = state.shape[0]
            s = state.repeat_interleave(n_goals, 0)
            kk = tile.repeat_interleave(n_goals, 0)
            goal = torch.arange(n_goals).repeat(n)
            # an option whose own true cost from here exceeds the step limit would be cut off: skip running it
            hopeless = (executor.true_costs(state, tile) >= self.option_step_limit).reshape(-1)
            end, end_tile, finished, failed, steps = run_options(sim, executor, s, kk, goal, self.option_step_limit,
                                                                 hopeless)
            car_steps += int(steps.sum())
            new_cell = executor.exit_cell(end, kk)
            model.append((cell, end, end_tile.clamp(max=n_tiles - 1), new_cell, finished, failed))
            advanced = (~finished & ~failed).nonzero().flatten()
            keep = advanced[self._keep(new_cell[advanced], gen)]
            state, tile, cell = end[keep], end_tile[keep], new_cell[keep]
            log("abstract/model_samples", n, k)
            if len(keep) == 0:
                break
        for k in reversed(range(len(model))):  # backward: exact on the sampled model
            cell_k, end, end_tile, new_cell, finished, failed = model[k]
            target = torch.zeros(len(end), dtype=torch.float32)
            going = ~finished & ~failed
            if bool(going.any()):
                target[going] = policy.entry_value(end[going], end_tile[going], new_cell[going])
            target = torch.where(failed, self.failure_cost, target).view(-1, n_goals)  # (n, G)
            sums = torch.zeros(n_cells, n_goals).index_add_(0, cell_k, target)
            counts = torch.zeros(n_cells).index_add_(0, cell_k, torch.ones(len(cell_k)))
            seen = counts > 0
            completion[k, seen] = sums[seen] / counts[seen, None]
            completion[k, ~seen] = completion[k, seen].mean(0)
        self.stats = {"car_steps": car_steps, "model_tiles": len(model),
                      "model_samples": sum(len(m[0]) for m in model)}
        return policy


class HRLController:
    """Greedy hierarchical execution: pick an option at each tile entry, follow it until the tile changes."""

    def __init__(self, policy: AbstractPolicy):
        self.policy = policy
        self.executor = policy.executor

    def reset(self, state: torch.Tensor, tile: torch.Tensor) -> None:
        self.tile = torch.full_like(tile, -1)
        self.prev_state = state
        self.goal = torch.zeros_like(tile)
        self.goals: list[int] = []

    def act(self, state: torch.Tensor, tile: torch.Tensor) -> torch.Tensor:
        entering = tile != self.tile
        if bool(entering.any()):
            left = (tile - 1).clamp(min=0)
            cell = torch.where(tile > 0, self.executor.exit_cell(state, left), 0)
            chosen = self.policy.choose(state, tile, cell)
            self.goal = torch.where(entering, chosen, self.goal)
            self.goals.append(int(self.goal[0]))
        self.tile = tile.clone()
        return self.executor.act(state, tile, self.goal)
