"""The Python API: learn and drive the racecar hierarchy from Python, on the CLI's own code path.

Every function here calls what ``ta-torch`` calls (``ta_torch.stages``), and every default is the CLI's
(``conf/config.yaml``; ``tests/test_api.py`` checks both), so a lap driven from Python is the ``ta-torch`` lap with the
same settings, state for state::

    import ta_torch as tt
    track = tt.standard_track("m2")
    library = tt.obtain_library("outputs/libraries")
    flat = tt.learn_flat(track)
    hrl = tt.learn_abstract(track, library)
    print(tt.flat_lap(flat).steps, tt.hrl_lap(hrl).steps)
    results = tt.run_track("m2", out_dir="outputs/api_m2")   # the whole run, files included
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from datetime import datetime
from pathlib import Path

from hydra import compose as hydra_compose
from hydra import initialize_config_dir
from omegaconf import DictConfig

import ta_torch.experiment as experiment
import ta_torch.stages as stages
from ta_torch.abstract.base import AbstractLearner
from ta_torch.abstract.dp import AbstractDP
from ta_torch.abstract.qlearning import AbstractQLearning
from ta_torch.config import CONF_DIR
from ta_torch.domain import GridSpacing
from ta_torch.evaluate import Lap
from ta_torch.learners.result import Logger, no_log
from ta_torch.learners.settings import QLearning, ValueIteration
from ta_torch.library import load_library, save_library
from ta_torch.option_learning import learn_library
from ta_torch.options import OptionLibrary
from ta_torch.partition import Airports, Partition, PseudoReward
from ta_torch.policy import ControllerSettings
from ta_torch.random_tracks import random_track
from ta_torch.stages import AbstractRun, FlatResult, HRLLap, flat_lap, hrl_lap, learn_flat
from ta_torch.track import STANDARD_TRACKS, Track, make_track, standard_track

DEFAULT_LIBRARY_DIR = "outputs/libraries"  # config library.dir


def obtain_library(directory: Path | str = DEFAULT_LIBRARY_DIR, spacing: GridSpacing | None = None,
                   partition: Partition | None = None, pseudo: PseudoReward | None = None, learner=None,
                   log: Logger = no_log) -> OptionLibrary:
    """The option library for these settings: loaded from ``directory`` if it is there, else learned and saved there.

    The file name is a hash of everything that defines the library (the CLI's ``library.dir`` uses the same names,
    so the CLI and Python share files). Defaults: ``GridSpacing()``, ``Partition()`` (5 x 5 x 4 goal cells),
    ``PseudoReward()``, ``ValueIteration()``: learning it takes about a minute on 2 cores, once.

    Returns:
        the library; ``library.path`` is its file (its option model is kept beside it).
    """
    spacing = GridSpacing() if spacing is None else spacing
    partition = Partition() if partition is None else partition
    pseudo = PseudoReward() if pseudo is None else pseudo
    learner = ValueIteration() if learner is None else learner
    path = stages.library_path(directory, spacing, partition, pseudo, learner)
    return stages.obtain_library(path, spacing, partition, pseudo, learner, log=log).library


def learn_abstract(track: Track, library: OptionLibrary, abstract: AbstractLearner | None = None,
                   log: Logger = no_log) -> AbstractRun:
    """Learn the abstract MDP of ``track`` over ``library``'s options.

    Args:
        abstract: ``AbstractDP()`` (the default: the DP on the stored option model) or ``AbstractQLearning()``
            (the paper's Algorithm 1, options run on the track).

    The DP's option model is kept beside the library's file (``library.path``), built the first time, as the CLI
    does; a library that has no file gets it built in memory.
    """
    return stages.learn_abstract(track, library, abstract, library.path, log=log)


def compose(overrides: Sequence[str] = ()) -> DictConfig:
    """The CLI's config with Hydra overrides applied, e.g. ``compose(["track=m2", "abstract=qlearning"])``."""
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return hydra_compose("config", overrides=list(overrides))


def track_overrides(track: Track | str) -> list[str]:
    """The config overrides that select ``track``: a standard name (``"m2"``), a tile string or a ``Track``."""
    if isinstance(track, Track):
        x, y, heading = track.start.x, track.start.y, math.degrees(track.start.heading)
        return ["track=custom", f"track.tiles={track.tiles}", f"track.start=[{x!r},{y!r},{heading!r}]",
                f"track.closed={str(track.closed).lower()}"]
    if track in STANDARD_TRACKS:
        return [f"track={track}"]
    make_track(track)  # a bad tile string is refused here, with the tile it names
    return ["track=custom", f"track.tiles={track}"]


def run_track(track: Track | str = "m1", overrides: Sequence[str] = (), out_dir: Path | str | None = None) -> dict:
    """Do what ``ta-torch`` does for a track: the flat baseline, the option library (loaded or learned), the
    abstract stage, both laps; writes results.json, trajectories/, TensorBoard events and figures into ``out_dir``
    (default ``outputs/runs/<time>_<track>``, as the CLI) and returns the results.

    Args:
        track: a standard name, a tile string or a ``Track``.
        overrides: more Hydra overrides, exactly as on the command line (``["abstract=qlearning", "seed=3"]``).
    """
    cfg = compose([*track_overrides(track), *overrides])
    if out_dir is None:
        name = track.name if isinstance(track, Track) else track
        out_dir = Path("outputs/runs") / f"{datetime.now():%Y-%m-%d_%H-%M-%S}_{name}"
    return experiment.run(cfg, out_dir)


__all__ = [
    "AbstractDP",
    "AbstractQLearning",
    "AbstractRun",
    "Airports",
    "ControllerSettings",
    "FlatResult",
    "GridSpacing",
    "HRLLap",
    "Lap",
    "OptionLibrary",
    "Partition",
    "PseudoReward",
    "QLearning",
    "Track",
    "ValueIteration",
    "compose",
    "flat_lap",
    "hrl_lap",
    "learn_abstract",
    "learn_flat",
    "learn_library",
    "load_library",
    "make_track",
    "obtain_library",
    "random_track",
    "run_track",
    "save_library",
    "standard_track",
    "track_overrides",
]
