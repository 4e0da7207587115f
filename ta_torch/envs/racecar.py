"""``ta_torch/Racecar-v0``: one car on a track as a Gymnasium environment (SPEC sections 1-2).

Actions are ``Discrete(9)``, ``a = 3 i + j``: heading change ``(i - 1) * 10`` degrees, speed change
``(j - 1) * 0.1`` (SPEC section 1). Every step costs ``-1``; ``terminated`` is True on the step that crosses the
finish line; ``truncated`` comes from the step limit (``max_episode_steps``, registered as 2000, the lap limit
``eval.max_steps``; Gymnasium's ``TimeLimit`` wrapper applies it). The car is stepped by the batched simulator
(``TrackSim``, one car); the episode so far is kept, and ``lap()`` exports it in the SPEC section 6 trajectory
format (``evaluate.Lap``), which ``reference.replay_trajectory`` replays step by step.

    env = gymnasium.make("ta_torch/Racecar-v0", track="m4", observation="local")   # after import ta_torch.envs

Observations (``observation="local"`` or ``"global"``) and starts (``start="spec"`` or ``"uniform"``) are
described in ``ta_torch.envs.observe``.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from ta_torch.envs.observe import EnvError, Observer, Starts, resolve_track, torch_generator
from ta_torch.evaluate import Lap
from ta_torch.sim import N_ACTIONS, TrackSim
from ta_torch.track import Track


class RacecarEnv(gym.Env):
    """One car on one track.

    Args:
        track: a standard track name (``m1``..``m4``), any tile string, or a ``Track``.
        observation: ``"local"`` (16 tile-local features, the default) or ``"global"`` ``(x, y, heading, v, k)``.
        start: ``"spec"`` (the SPEC start state, the default) or ``"uniform"`` (exploring starts over the track).
        render_mode: None or ``"rgb_array"`` (the car and its trail drawn over the track by ``plots.CarView``).

    ``info`` holds ``tile``, ``crashed`` and ``finished`` (``reset``: ``tile`` only).
    """

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, track: str | Track = "m1", observation: str = "local", start: str = "spec",
                 render_mode: str | None = None):
        self.track = resolve_track(track)
        self.observer = Observer(self.track, observation)
        self.starts = Starts(self.track, start)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise EnvError(f"render_mode={render_mode!r} is unknown; use None or 'rgb_array'")
        self.render_mode = render_mode
        self.sim = TrackSim(self.track)
        self.observation_space = self.observer.space
        self.action_space = spaces.Discrete(N_ACTIONS)
        self._generator: torch.Generator | None = None
        self._view = None
        self.state, self.tile = self.sim.start(1)
        self._states: list[list[float]] = []
        self._actions: list[int] = []
        self._finished = False

    def _obs(self) -> np.ndarray:
        return self.observer(self.state, self.tile)[0].numpy()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None or self._generator is None:
            self._generator = torch_generator(self.np_random)
        self.state, self.tile = self.starts.sample(1, self._generator)
        self._states = [[*self.state[0].tolist(), int(self.tile[0])]]
        self._actions = []
        self._finished = False
        return self._obs(), {"tile": int(self.tile[0])}

    def step(self, action):
        a = int(action)
        if not 0 <= a < N_ACTIONS:
            raise ValueError(f"action must be in [0, {N_ACTIONS}); got {action!r}")
        out = self.sim.step(self.state, self.tile, torch.tensor([a]))
        self.state, self.tile = out.state, out.tile
        self._actions.append(a)
        self._states.append([*self.state[0].tolist(), int(self.tile[0])])
        self._finished = bool(out.finished[0])
        info = {"tile": int(self.tile[0]), "crashed": bool(out.crashed[0]), "finished": self._finished}
        return self._obs(), -1.0, self._finished, False, info

    def lap(self, policy: str = "env") -> Lap:
        """The episode so far as a SPEC section 6 trajectory (``Lap.to_json()``, ``Lap.save(path)``).

        ``policy`` names who drove it (``"dqn"``, ``"ppo"``, ...). Only an episode from the SPEC start state
        (``start="spec"``) is a lap the reference replays from its first state."""
        return Lap(self.track.tiles, policy, [list(s) for s in self._states], list(self._actions), self._finished)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._view is None:
            from ta_torch.plots import CarView  # matplotlib only when a frame is asked for

            self._view = CarView(self.track)
        return self._view.frame(self._states, len(self._actions))

    def close(self):
        self._view = None
