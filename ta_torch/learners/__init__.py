"""Low-level learners behind one small interface: ``learner.learn(domain, true_values, log) -> LowLevelResult``.

The Hydra group ``low_level`` builds one of these with ``_target_``; the flat baseline and the options use
the same instance.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from ta_torch.learners.base import LowLevelResult, check_rates, no_log
from ta_torch.learners.qlearning import q_learning
from ta_torch.learners.value_iteration import value_iteration


class LearnerError(ValueError):
    pass


@dataclass
class ValueIteration:
    """Synchronous fitted value iteration over the grid nodes (see ``value_iteration``)."""

    max_sweeps: int = 300
    tol: float = 1e-3
    chunk_nodes: int = 16384

    def __post_init__(self):
        if self.max_sweeps < 1:
            raise LearnerError(f"low_level.max_sweeps must be >= 1; got {self.max_sweeps}")
        if not self.tol > 0:
            raise LearnerError(f"low_level.tol must be > 0; got {self.tol}")
        if self.chunk_nodes < 1:
            raise LearnerError(f"low_level.chunk_nodes must be >= 1; got {self.chunk_nodes}")

    def describe(self) -> dict:
        return {"name": "value_iteration", **asdict(self)}

    def learn(self, domain, true_values: bool = False, log=no_log, checkpoint=None) -> LowLevelResult:
        return value_iteration(domain, self.max_sweeps, self.tol, self.chunk_nodes, true_values=true_values, log=log,
                               checkpoint=checkpoint)


@dataclass
class QLearning:
    """Epsilon-greedy batched Q-learning on interpolated Q-grids (see ``q_learning``)."""

    n_cars: int = 4096
    n_steps: int = 300
    alpha: float = 0.3
    epsilon_start: float = 0.5
    epsilon_end: float = 0.05
    rollout_len: int = 15
    steps_per_tile: int = 150
    window: int = 2
    refresh: float = 0.1
    start_share: float = 0.0
    seed: int = 0

    def __post_init__(self):
        for key in ("n_cars", "n_steps", "rollout_len", "window"):
            if getattr(self, key) < 1:
                raise LearnerError(f"low_level.{key} must be >= 1; got {getattr(self, key)}")
        if self.steps_per_tile < 0:
            raise LearnerError(f"low_level.steps_per_tile must be >= 0; got {self.steps_per_tile}")
        for key in ("refresh", "start_share"):
            if not 0 <= getattr(self, key) <= 1:
                raise LearnerError(f"low_level.{key} must be in [0, 1]; got {getattr(self, key)}")
        check_rates("low_level", self, LearnerError)

    def describe(self) -> dict:
        return {"name": "qlearning", **asdict(self)}

    def learn(self, domain, true_values: bool = False, log=no_log, checkpoint=None) -> LowLevelResult:
        return q_learning(domain, self.n_cars, self.n_steps, self.alpha, self.epsilon_start, self.epsilon_end,
                          self.rollout_len, self.steps_per_tile, self.window, self.refresh, self.start_share,
                          true_values=true_values, seed=self.seed, log=log, checkpoint=checkpoint)


__all__ = ["LearnerError", "LowLevelResult", "QLearning", "ValueIteration"]
