"""Algorithm 1 of the paper (SPEC section 5): MAXQ completion values learned by cars running options on the track.

Thousands of cars lap at once, epsilon-greedy over options. When option ``g`` chosen at ``(k, c)`` ends in
``(k + 1, c')`` at ``s'``: ``C(k, c, g) <- (1 - alpha) C + alpha * min_g' [V_g'(f_{k+1}(s')) + C(k + 1, c', g')]``
with ``C = 0`` past the finish. An option cut off at the step limit records ``failure_cost`` for the entry and
option that chose it. Cars sharing one ``(k, c, g)`` in a batch are **averaged** (``index_add_`` of targets
and counts) before the update, so the reduction is explicit.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import torch

from ta_torch.abstract.base import AbstractError, AbstractResult, check_settings
from ta_torch.errors import check_rates
from ta_torch.frames import TrackFrames
from ta_torch.learners.base import no_log
from ta_torch.options import OptionExecutor, OptionLibrary
from ta_torch.policy import AbstractPolicy
from ta_torch.sim import TrackSim
from ta_torch.track import Track


def _average_update_(completion: torch.Tensor, entry: torch.Tensor, target: torch.Tensor, alpha: float) -> None:
    """``C[e] += alpha * (mean of targets at e - C[e])`` for the flat entries ``e`` hit in this batch."""
    flat = completion.view(-1)
    sums = torch.zeros_like(flat).index_add_(0, entry, target)
    counts = torch.zeros_like(flat).index_add_(0, entry, torch.ones_like(target))
    hit = counts > 0
    flat[hit] += alpha * (sums[hit] / counts[hit] - flat[hit])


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
        check_settings(self, ("n_cars", "n_steps", "option_step_limit", "lap_step_limit"))
        check_rates("abstract", self, AbstractError)

    @property
    def model_settings(self) -> None:
        """Algorithm 1 runs its options on the track: it reads no stored option model."""
        return None

    def describe(self) -> dict:
        return {"name": "qlearning", **asdict(self)}

    def learn(self, track: Track, library: OptionLibrary, model=None, log=no_log) -> AbstractResult:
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
        return AbstractResult(policy, {"laps": laps, "failed_options": fails, "car_steps": self.n_steps * n})
