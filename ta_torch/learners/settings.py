"""The low-level learners' settings, as the Hydra group ``low_level`` builds them with ``_target_``
(``ta_torch.learners.settings.ValueIteration`` or ``.QLearning``): each checks its keys, describes itself and learns a
domain, ``learner.learn(domain, true_values, log) -> LowLevelResult``. The flat baseline and the options use the same
instance.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from types import SimpleNamespace

from omegaconf import OmegaConf

from ta_torch.domain import OptionDomain
from ta_torch.errors import UserError, check_positive_int, check_rates
from ta_torch.learners.qlearning import BOOTSTRAPS, STARTS, q_learning
from ta_torch.learners.result import LowLevelResult, no_log
from ta_torch.learners.value_iteration import value_iteration


class LearnerError(UserError, ValueError):
    """A low-level learner setting that cannot run; the message names the key and what is accepted."""


@dataclass
class ValueIteration:
    """Synchronous fitted value iteration over the grid nodes (see ``value_iteration``)."""

    max_sweeps: int = 300
    tol: float = 1e-3
    chunk_nodes: int = 16384
    stops_first: bool = True
    alternate: bool = False

    def __post_init__(self):
        for key in ("max_sweeps", "chunk_nodes"):
            check_positive_int(f"low_level.{key}", getattr(self, key), LearnerError)
        if not self.tol > 0:
            raise LearnerError(f"low_level.tol must be > 0; got {self.tol}")
        for key in ("stops_first", "alternate"):
            if not isinstance(getattr(self, key), bool):
                raise LearnerError(f"low_level.{key} must be true or false; got {getattr(self, key)!r}")

    def describe(self) -> dict:
        return {"name": "value_iteration", **asdict(self)}

    def sweep_args(self) -> dict:
        """The keyword arguments of ``value_iteration`` these settings give."""
        return asdict(self)

    def learn(self, domain, true_values: bool = False, log=no_log, checkpoint=None) -> LowLevelResult:
        return value_iteration(domain, true_values=true_values, log=log, checkpoint=checkpoint, **self.sweep_args())


# The settings the option library replaces (config low_level=qlearning, ``options:``): exploring starts from every
# (node, action) pair, one step each, with value iteration's operator, so both learners share a fixed point.
OPTION_SETTINGS = {"n_cars": 4096, "starts": "nodes", "sweeps": 6, "rollout_len": 1, "alpha": 1.0, "bootstrap": "nodes"}


@dataclass
class QLearning:
    """Epsilon-greedy batched Q-learning on interpolated Q-grids (see ``q_learning``).

    The fields are the flat baseline's settings. ``options`` holds the settings that differ for option domains
    (the library): its keys are field names and replace those fields there (e.g. ``{"starts": "nodes"}``).
    """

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
    starts: str = "jitter"
    sweeps: float = 6.0
    shuffle: float = 0.1
    bootstrap: str = "actions"
    seed: int = 0
    options: dict = field(default_factory=lambda: dict(OPTION_SETTINGS))

    def __post_init__(self):
        if not isinstance(self.options, dict):  # a Hydra DictConfig
            self.options = OmegaConf.to_container(self.options, resolve=True) if self.options is not None else {}
        names = [f.name for f in fields(self) if f.name != "options"]
        for key in self.options:
            if key not in names:
                raise LearnerError(f"low_level.options.{key} is not a Q-learning setting; the settings are "
                                   f"{', '.join(names)}")
        _check_qlearning("low_level", self.settings(for_options=False))
        _check_qlearning("low_level.options", self.settings(for_options=True))

    def settings(self, for_options: bool) -> dict:
        """The keyword arguments of ``q_learning`` for the flat baseline or for option domains."""
        base = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "options"}
        return {**base, **self.options} if for_options else base

    def describe(self) -> dict:
        return {"name": "qlearning", **asdict(self)}

    def learn(self, domain, true_values: bool = False, log=no_log, checkpoint=None) -> LowLevelResult:
        return q_learning(domain, **self.settings(isinstance(domain, OptionDomain)), true_values=true_values,
                          log=log, checkpoint=checkpoint)


def _check_qlearning(group: str, s: dict) -> None:
    """Refuse Q-learning settings ``s`` that cannot run, naming the key as ``<group>.<key>``."""
    for key in ("n_cars", "n_steps", "rollout_len", "window"):
        check_positive_int(f"{group}.{key}", s[key], LearnerError)
    steps = s["steps_per_tile"]
    if not isinstance(steps, int) or isinstance(steps, bool) or steps < 0:
        raise LearnerError(f"{group}.steps_per_tile must be an integer >= 0; got {steps!r}")
    for key in ("refresh", "start_share", "shuffle"):
        if not 0 <= s[key] <= 1:
            raise LearnerError(f"{group}.{key} must be in [0, 1]; got {s[key]}")
    for key, accepted in (("starts", STARTS), ("bootstrap", BOOTSTRAPS)):
        if s[key] not in accepted:
            raise LearnerError(f"{group}.{key} must be one of {', '.join(accepted)}; got {s[key]!r}")
    if not s["sweeps"] > 0:
        raise LearnerError(f"{group}.sweeps must be > 0; got {s['sweeps']}")
    check_rates(group, SimpleNamespace(**s), LearnerError)
