"""Low-level learners behind one small interface: ``learner.learn(domain, true_values, log) -> LowLevelResult``.

The Hydra group ``low_level`` builds one of these with ``_target_``; the flat baseline and the options use
the same instance.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from ta_torch.errors import UserError, check_positive_int, check_rates
from ta_torch.learners.base import LowLevelResult, no_log
from ta_torch.learners.qlearning import q_learning
from ta_torch.learners.value_iteration import value_iteration


class LearnerError(UserError, ValueError):
    """A low-level learner setting that cannot run; the message names the key and what is accepted."""


@dataclass
class ValueIteration:
    """Synchronous fitted value iteration over the grid nodes (see ``value_iteration``)."""

    max_sweeps: int = 300
    tol: float = 1e-3
    chunk_nodes: int = 16384

    def __post_init__(self):
        for key in ("max_sweeps", "chunk_nodes"):
            check_positive_int(f"low_level.{key}", getattr(self, key), LearnerError)
        if not self.tol > 0:
            raise LearnerError(f"low_level.tol must be > 0; got {self.tol}")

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
            check_positive_int(f"low_level.{key}", getattr(self, key), LearnerError)
        if not isinstance(self.steps_per_tile, int) or isinstance(self.steps_per_tile, bool) or self.steps_per_tile < 0:
            raise LearnerError(f"low_level.steps_per_tile must be an integer >= 0; got {self.steps_per_tile!r}")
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
