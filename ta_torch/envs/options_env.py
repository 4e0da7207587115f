"""``ta_torch/RacecarOptions-v0``: the abstract MDP (SPEC section 5) as a Gymnasium environment.

An action is a goal cell ``g``: the step runs option ``g`` of the loaded option library for the car's tile type
(``executor.run_options``, greedy on the option's values, in the option frame's numbering: a right turn's cells are
mirrored) until the car leaves the tile, crosses the finish line, or is cut off after ``option_step_limit`` steps.
The reward is minus the car steps it took. ``terminated`` is True when the car finished; ``truncated`` when the
episode has taken ``max_episode_steps`` car steps. Algorithm 1 (``ta_torch.abstract``) is one agent of this MDP;
any other can now learn at the same level.

Observation, a ``Dict``:
- ``tile``: ``Discrete(K)``, the tile ``k`` the car is in;
- ``cell``: ``Discrete(G)``, the goal cell it entered ``k`` through (0 at the start; after an option that was cut
  off, the car is still in ``k`` and the cell stays);
- ``state``: the 16 tile-local features of the car's continuous state (``observe``), where the next option starts.

``info``: ``steps`` (car steps of the option), ``failed`` (cut off), ``finished``.

The library: ``library=<path>`` to a library file that ``ta-torch`` wrote (``outputs/libraries/options-*.safetensors``;
its grid, partition and pseudo-reward are read from its metadata and checked), an ``OptionLibrary``, or
``learn_tiny=True`` to learn a small one first (3 x 1 x 1 goal sets on a 0.25 m grid by value iteration: about a
second of CPU, laps far from the real library's).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import torch
from gymnasium import spaces

from ta_torch.envs.observe import EnvError, Observer, resolve_track
from ta_torch.errors import check_positive_int
from ta_torch.executor import OptionExecutor, run_options
from ta_torch.frames import TrackFrames
from ta_torch.options import OptionLibrary
from ta_torch.track import Track

TINY = {"dx": 0.25, "partition": (3, 1, 1)}  # what learn_tiny=True learns


def load_library_file(path: str | Path) -> OptionLibrary:
    """A library file with the settings its own metadata names (``library.load_library`` checks them all)."""
    from ta_torch.domain import GridSpacing
    from ta_torch.library import load_library, read_metadata
    from ta_torch.partition import Partition, PseudoReward

    path = Path(path)
    if not path.is_file():
        raise EnvError(f"library={str(path)!r} is not a file; pass an option library written by ta-torch "
                       "(outputs/libraries/options-*.safetensors), or learn_tiny=True")
    meta = read_metadata(path)
    try:
        spacing = GridSpacing(**json.loads(meta["spacing"]))
        partition = Partition(**json.loads(meta["partition"]))
        pseudo = PseudoReward(**json.loads(meta["pseudo_reward"]))
        learner = json.loads(meta["learner"])
    except (KeyError, TypeError, json.JSONDecodeError) as err:
        raise EnvError(f"library={str(path)!r}: its metadata does not describe an option library ({err})") from None
    return load_library(path, spacing, partition, pseudo, learner)


def learn_tiny_library() -> OptionLibrary:
    from ta_torch.domain import GridSpacing
    from ta_torch.learners.settings import ValueIteration
    from ta_torch.option_learning import learn_library
    from ta_torch.partition import Partition, PseudoReward

    return learn_library(GridSpacing(TINY["dx"], TINY["dx"]), Partition(*TINY["partition"]), PseudoReward(),
                         ValueIteration())


class RacecarOptionsEnv(gym.Env):
    """One car on one track, one step per option.

    Args:
        track: a standard track name, a tile string or a ``Track``.
        library: a library file path or an ``OptionLibrary``.
        learn_tiny: learn a tiny library instead (``TINY``); only when no library is given.
        option_step_limit: car steps after which an option is cut off (the abstract learners' 100).
        max_episode_steps: car steps after which the episode is truncated (the lap limit, 2000).
    """

    metadata: ClassVar[dict] = {"render_modes": []}

    def __init__(self, track: str | Track = "m1", library: str | Path | OptionLibrary | None = None,
                 learn_tiny: bool = False, option_step_limit: int = 100, max_episode_steps: int = 2000):
        self.track = resolve_track(track)
        if library is None and not learn_tiny:
            raise EnvError("ta_torch/RacecarOptions-v0 needs an option library: pass library=<path> (a file that "
                           "ta-torch wrote, outputs/libraries/options-*.safetensors) or an OptionLibrary, or "
                           "learn_tiny=True to learn a small 3x1x1 one on a 0.25 m grid first")
        if library is not None and learn_tiny:
            raise EnvError("pass either library=... or learn_tiny=True, not both")
        if isinstance(library, OptionLibrary):
            self.library = library
        elif library is not None:
            self.library = load_library_file(library)
        else:
            self.library = learn_tiny_library()
        self.option_step_limit = check_positive_int("option_step_limit", option_step_limit, EnvError)
        self.max_episode_steps = check_positive_int("max_episode_steps", max_episode_steps, EnvError)
        self.executor = OptionExecutor(self.library, TrackFrames(self.track))
        self.observer = Observer(self.track, "local")
        self.n_goals = self.library.n_goals
        self.action_space = spaces.Discrete(self.n_goals)
        self.observation_space = spaces.Dict({
            "tile": spaces.Discrete(self.track.n_tiles), "cell": spaces.Discrete(self.n_goals),
            "state": self.observer.space,
        })
        self.render_mode = None
        self._reset_state()

    def _reset_state(self) -> None:
        self.state, self.tile = self.executor.sim.start(1)
        self.cell = torch.zeros(1, dtype=torch.long)
        self.car_steps = 0

    def _obs(self) -> dict[str, Any]:
        return {"tile": int(self.tile[0]), "cell": int(self.cell[0]),
                "state": self.observer(self.state, self.tile)[0].numpy()}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)  # the start state and the options are deterministic: the seed changes nothing
        self._reset_state()
        return self._obs(), {}

    def step(self, action):
        g = int(action)
        if not 0 <= g < self.n_goals:
            raise ValueError(f"action must be a goal cell in [0, {self.n_goals}); got {action!r}")
        limit = min(self.option_step_limit, self.max_episode_steps - self.car_steps)
        run = run_options(self.executor, self.state, self.tile, torch.tensor([g]), limit)
        left = self.tile
        advanced = bool(run.tile[0] != left[0])
        finished, failed = bool(run.finished[0]), bool(run.failed[0])
        if advanced:  # the cell the car entered the next tile through, in the option frame of the tile it left
            self.cell = self.executor.exit_cell(run.state, left)
        self.state, self.tile = run.state, run.tile
        steps = int(run.steps[0])
        self.car_steps += steps
        truncated = not finished and self.car_steps >= self.max_episode_steps
        return self._obs(), -float(steps), finished, truncated, {"steps": steps, "failed": failed,
                                                                  "finished": finished}
