"""The stages of a run as plain functions: the flat baseline, the option library, the abstract stage and the laps.

These are the functions both ``ta-torch`` (``experiment.run``) and the Python API (``ta_torch.api``) call, with the
same defaults, so a lap driven from Python is the CLI's lap state for state. None of them writes anything but the
option library and the option model (a directory beside the library) where asked; results.json, trajectories and
TensorBoard are ``experiment``'s.

Each learning stage is timed as SPEC section 6 asks: process CPU seconds and wall seconds of the learning itself
(``cpu_s``, ``wall_s``), apart from loading files and from the lap.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import torch

import ta_torch.fused as fused
from ta_torch.abstract.base import AbstractLearner, AbstractResult
from ta_torch.abstract.dp import AbstractDP
from ta_torch.domain import GridSpacing, TrackDomain
from ta_torch.evaluate import FlatController, Lap, drive
from ta_torch.learners.result import Logger, no_log
from ta_torch.learners.settings import ValueIteration
from ta_torch.library import defining_metadata, library_name, load_library, save_library
from ta_torch.option_learning import learn_library
from ta_torch.option_model import model_dir, obtain_model, track_contexts
from ta_torch.options import OptionLibrary, track_kinds
from ta_torch.partition import Partition, PseudoReward
from ta_torch.policy import ControllerSettings, Decisions, HRLController
from ta_torch.track import Track

logger = logging.getLogger("ta_torch")

MAX_STEPS = 2000  # a greedy lap not finished by then counts as failed (config eval.max_steps)


def timed(fn: Callable):
    """``(fn(), {"cpu_s": process CPU seconds, "wall_s": wall seconds})``."""
    cpu0, wall0 = time.process_time(), time.perf_counter()
    out = fn()
    return out, {"cpu_s": time.process_time() - cpu0, "wall_s": time.perf_counter() - wall0}


def check_finite(stage: str, *tensors: torch.Tensor | None) -> None:
    """Stop with a message naming the stage where a learned table holds NaN or infinite values."""
    for t in tensors:
        if t is not None and not bool(torch.isfinite(t).all()):
            raise FloatingPointError(f"stage {stage!r} produced NaN or infinite values; the run stops here "
                                     "(lower the learning rate or check the grid and pseudo-reward settings)")


def default_workers() -> int:
    """How many independent jobs (the two tile types' option sets or outcome tables) run side by side: the run's
    torch threads, at most 2."""
    return max(1, min(2, torch.get_num_threads()))


# --- the flat baseline ---------------------------------------------------------------------------------------------


@dataclass
class FlatResult:
    """A learned flat baseline: the track's grid (``domain``) and its action costs ``q`` ``(n_nodes, 1, 9)``.

    Attributes:
        stats: the learner's counters (sweeps, updates, ...); ``cpu_s``, ``wall_s``: its learning time.
    """

    domain: TrackDomain
    q: torch.Tensor
    learner: dict
    stats: dict
    cpu_s: float
    wall_s: float

    @property
    def track(self) -> Track:
        return self.domain.track


def learn_flat(track: Track, spacing: GridSpacing | None = None, learner=None, log: Logger = no_log,
               checkpoint=None) -> FlatResult:
    """Learn the flat baseline over the whole track (default: value iteration on the 0.05 m grid).

    Args:
        track: the track (``make_track``, ``standard_track``, ``random_track``).
        spacing: the value grid (default ``GridSpacing()``: 0.05 m, 10 degrees, 0.1 per step).
        learner: a low-level learner (default ``ValueIteration()``; or ``QLearning()``).
        log: ``log(tag, value, step)`` for learning curves.
        checkpoint: a ``checkpoint.Checkpoint`` to save and resume the learning (None: none).
    """
    spacing = GridSpacing() if spacing is None else spacing
    learner = ValueIteration() if learner is None else learner
    domain = TrackDomain(track, spacing)
    result, times = timed(lambda: learner.learn(domain, log=log, checkpoint=checkpoint))
    check_finite("flat", result.q)
    return FlatResult(domain, result.q, learner.describe(), result.stats, times["cpu_s"], times["wall_s"])


def flat_lap(flat: FlatResult, max_steps: int = MAX_STEPS) -> Lap:
    """The flat baseline's greedy lap from the start state (``Lap.finished`` is False if cut at ``max_steps``)."""
    return drive(flat.track, FlatController(flat.domain, flat.q), "flat", max_steps)


# --- the option library --------------------------------------------------------------------------------------------


def library_path(directory: Path | str, spacing: GridSpacing, partition: Partition, pseudo: PseudoReward,
                 learner) -> Path:
    """The library file in ``directory`` named by a hash of what defines the library (runs that agree share it)."""
    return Path(directory) / library_name(defining_metadata(spacing, partition, pseudo, learner.describe()))


class ObtainedLibrary(NamedTuple):
    """An option library and how it was obtained: ``loaded`` from ``path``, or learned and saved there."""

    library: OptionLibrary
    path: Path
    loaded: bool


def obtain_library(path: Path | str, spacing: GridSpacing, partition: Partition, pseudo: PseudoReward, learner,
                   reuse: bool = True, log: Logger = no_log, checkpoint=None,
                   workers: int | None = None) -> ObtainedLibrary:
    """Load the library at ``path`` if it exists (and ``reuse``), else learn it and save it there atomically.

    A file that exists but was made with other settings is refused with a message that says what differs (it is
    never overwritten).
    """
    path = Path(path)
    if reuse and path.exists():
        lib = load_library(path, spacing, partition, pseudo, learner.describe())
        logger.info("option library: loaded %s (learned in %.1f s CPU)", path, lib.stats.get("cpu_s", float("nan")))
        return ObtainedLibrary(lib, path, True)
    workers = default_workers() if workers is None else workers
    lib = learn_library(spacing, partition, pseudo, learner, log=log, checkpoint=checkpoint, workers=workers)
    for kind, opts in lib.sets.items():
        check_finite(f"option library ({kind})", *(table.values for table in opts.tables().values()))
    _, saved = timed(lambda: save_library(lib, path, workers))
    logger.info(
        "option library: learned in %.1f s CPU (%.1f s wall), saved to %s (%.1f MB) in %.1f s", lib.stats["cpu_s"],
        lib.stats["wall_s"], path, path.stat().st_size / 1e6, saved["wall_s"])
    return ObtainedLibrary(lib, path, False)


def option_model(track: Track, library: OptionLibrary, abstract: AbstractLearner, path: Path | str | None = None,
                 contexts=None, workers: int | None = None):
    """The stored option model an abstract learner reads, for the track's tile contexts (or ``contexts``):
    ``(tables by context, summary)``; ``(None, None)`` for a learner that reads none.

    With the library's file ``path``, the tables are loaded from the directory beside it, the missing ones built
    and saved there; without one they are built in memory.
    """
    settings = abstract.model_settings
    if settings is None:
        return None, None
    contexts = track_contexts(track.tiles) if contexts is None else contexts
    workers = default_workers() if workers is None else workers
    directory = None if path is None else model_dir(path, library, settings)
    return obtain_model(directory, library, settings, contexts, logger.info, workers=workers)


# --- the abstract stage and the hierarchical lap -------------------------------------------------------------------


@dataclass
class AbstractRun:
    """A learned abstract stage on a track.

    Attributes:
        result: the learner's ``AbstractResult`` (the policy: completion values and the option executor; counters).
        abstract: the abstract learner (its settings: the option step limit and failure cost the lap uses too).
        cpu_s, wall_s: the abstract stage's learning time (SPEC's "abstract learning time"), without the option
            model and reading the library.
        model_info: how the option model was obtained (None: the learner reads none).
        read_s: reading (checking, decompressing) the library's tables the stage uses; warm_up_s: loading the
            compiled path (numba, ``ta_torch.fused``), both before the stage is timed.
    """

    track: Track
    library: OptionLibrary
    abstract: AbstractLearner
    result: AbstractResult
    cpu_s: float
    wall_s: float
    model_info: dict | None = None
    read_s: dict = field(default_factory=dict)
    warm_up_s: float = 0.0


def learn_abstract(track: Track, library: OptionLibrary, abstract: AbstractLearner | None = None,
                   library_file: Path | str | None = None, log: Logger = no_log,
                   workers: int | None = None) -> AbstractRun:
    """Learn the abstract MDP of ``track`` over ``library``'s options (default: the DP on the stored option model).

    Args:
        library_file: the library's file: its option model is kept in a directory beside it (built once, then
            loaded); None: the option model is built in memory.
    """
    abstract = AbstractDP() if abstract is None else abstract
    # the compiled path (numba) loaded (compiled, the first time on a machine) before the option model and the abstract
    # stage are timed, and after the library, so that compiling does not add to the memory of learning it
    warm_up_s = fused.warm_up()
    model, model_info = option_model(track, library, abstract, library_file, workers=workers)
    # the tables the abstract stage reads for the track's tiles, read (checked, decompressed) before it is timed: the
    # true costs, and the options' own tables where the stage runs options (the greedy lap reads them afterwards)
    runs_options = abstract.model_settings is None
    _, read_s = timed(lambda: library.read(track_kinds(track.tiles), None if runs_options else ("v_true",)))
    result, times = timed(lambda: abstract.learn(track, library, model=model, log=log))
    policy = result.policy
    check_finite("abstract", policy.completion if policy.entry is None else policy.entry.finite_values())
    return AbstractRun(track, library, abstract, result, times["cpu_s"], times["wall_s"], model_info, read_s,
                       warm_up_s=warm_up_s)


@dataclass
class HRLLap(Lap):
    """A hierarchical lap (``Lap``) and the controller's record of it.

    Attributes:
        decisions: every option choice (``policy.Decisions``: tile, cell, option, predicted and realised steps).
        options: the option chosen at each decision, in order; cutoffs: how many options were cut off.
        cpu_s: the lap's CPU seconds (the simulator's steps and the controller's); controller_cpu_s: the
            controller's own (``HRLController.cpu_s``: its choices, look-ahead included, and the options' greedy
            actions); read_s: reading (checking, decompressing) the options' tables it drives with, before the lap
            is timed (``timed``'s dict).
    """

    decisions: Decisions | None = None
    options: list = field(default_factory=list)
    cutoffs: int = 0
    cpu_s: float = 0.0
    read_s: dict = field(default_factory=dict)
    controller_cpu_s: float = 0.0


def hrl_lap(run: AbstractRun, controller: ControllerSettings | None = None, max_steps: int = MAX_STEPS) -> HRLLap:
    """The hierarchical policy's greedy lap from the start state (default controller: ``ControllerSettings()``,
    the CLI's)."""
    settings = ControllerSettings() if controller is None else controller
    ctl = HRLController(run.result.policy, run.abstract.option_step_limit, settings, run.abstract.failure_cost)
    # the options' tables the lap drives with, read before it is timed (as the abstract stage's are)
    _, read_s = timed(lambda: run.library.read(track_kinds(run.track.tiles)))
    lap, times = timed(lambda: drive(run.track, ctl, "hrl", max_steps))
    return HRLLap(lap.track, lap.policy, lap.states, lap.actions, lap.finished, ctl.decisions(), ctl.goals,
                  ctl.cutoffs, times["cpu_s"], read_s, ctl.cpu_s)


__all__ = [
    "MAX_STEPS",
    "AbstractRun",
    "FlatResult",
    "HRLLap",
    "ObtainedLibrary",
    "check_finite",
    "default_workers",
    "flat_lap",
    "hrl_lap",
    "learn_abstract",
    "learn_flat",
    "library_path",
    "obtain_library",
    "option_model",
    "timed",
]
