"""The abstract learners' one interface: a track and an option library in, completion values out.

Every abstract learner (the Hydra group ``abstract``) has:
- ``option_step_limit``: an option still running after this many steps is cut off and fails, while learning and in
  the controller that drives the learned policy;
- ``model_settings``: the ``option_model.ModelSettings`` of the stored option model it reads, or ``None`` when it
  reads none (the app then builds or loads nothing for it);
- ``describe()``: its settings, for results and file names;
- ``learn(track, library, model=None, log=no_log) -> AbstractResult``; ``model`` is the stored option model by
  context (``option_model.obtain_model``), handed only to learners whose ``model_settings`` is not ``None``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import torch

from ta_torch.errors import UserError, check_positive_int
from ta_torch.policy import AbstractPolicy

if TYPE_CHECKING:
    from ta_torch.option_model import ContextModel, ModelSettings
    from ta_torch.options import OptionLibrary
    from ta_torch.track import Track


class AbstractError(UserError, ValueError):
    """An abstract learner setting that cannot run; the message names the key and what is accepted."""


@dataclass
class AbstractResult:
    """What an abstract learner returns: the policy and counters for reports (laps, samples, ...)."""

    policy: AbstractPolicy
    stats: dict = field(default_factory=dict)


class AbstractLearner(Protocol):
    option_step_limit: int

    @property
    def model_settings(self) -> ModelSettings | None: ...

    def describe(self) -> dict: ...

    def learn(self, track: Track, library: OptionLibrary, model: dict[str, ContextModel] | None = None,
              log: Callable[[str, float, int], None] = ...) -> AbstractResult: ...


def check_settings(learner, counts: tuple[str, ...]) -> None:
    """Refuse step limits and counts below one and failure costs that are not positive."""
    for key in counts:
        check_positive_int(f"abstract.{key}", getattr(learner, key), AbstractError)
    if learner.threads is not None:
        check_positive_int("abstract.threads", learner.threads, AbstractError)
    if not (isinstance(learner.failure_cost, (int, float)) and 0 < learner.failure_cost < float("inf")):
        raise AbstractError("abstract.failure_cost must be a positive finite cost (steps); "
                            f"got {learner.failure_cost!r}")


# A failed option's cost must exceed what the rest of any lap can cost, or the abstract learner prefers failing to
# driving on. Laps cost about 3 steps a tile (m4: 149 steps over 54 tiles; random 400-tile laps 3.2-3.5): a failure
# cost of at least FAILURE_STEPS_PER_TILE steps per tile of the track keeps a margin.
FAILURE_STEPS_PER_TILE = 5


def check_failure_cost(learner, n_tiles: int) -> None:
    """Refuse a failure cost too small for a track of ``n_tiles`` tiles (see ``FAILURE_STEPS_PER_TILE``)."""
    need = FAILURE_STEPS_PER_TILE * n_tiles
    if learner.failure_cost < need:
        raise AbstractError(f"abstract.failure_cost={learner.failure_cost:g} is below what the rest of a lap of this "
                            f"{n_tiles}-tile track can cost ({FAILURE_STEPS_PER_TILE} steps a tile: {need}), so the "
                            f"abstract learner would prefer failing an option to driving on; set "
                            f"abstract.failure_cost={10 * need} (or more)")


def fill_unseen(values: torch.Tensor, seen: torch.Tensor, failure_cost: float) -> torch.Tensor:
    """Completion values of one tile ``(n_cells, G)`` with the entries no sample reached filled pessimistically:
    an option no sample of a cell ran takes its worst value over the tile's other cells, and the failure cost
    where no sample of the tile ran it at all (never the optimistic 0 of SPEC section 4)."""
    worst = torch.where(seen, values, -float("inf")).amax(0)
    worst = torch.where(seen.any(0), worst, failure_cost)
    return torch.where(seen, values, worst[None])
