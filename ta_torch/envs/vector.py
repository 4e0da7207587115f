"""``make_vec("ta_torch/Racecar-v0", num_envs=N, vectorization_mode="vector_entry_point")``: N cars, one batch.

Every ``step`` moves every car with ONE ``TrackSim.step`` call (no loop over cars) and computes every observation
in one batched call; the whole batch lives in ``(N, 4)`` float64 states and ``(N,)`` tiles, and finished cars are
reset with a mask (the pattern of Gymnasium's vectorised CartPole).

Autoreset (``metadata["autoreset_mode"]``, Gymnasium 1.x):
- ``AutoresetMode.NEXT_STEP`` (the default, Gymnasium's own default): the step that terminates or truncates a car
  returns its last observation; the car's NEXT step ignores its action, resets it and returns the first
  observation of a new episode with reward 0 and ``terminated = truncated = False``.
- ``AutoresetMode.SAME_STEP``: the terminating step resets the car at once and returns the new episode's first
  observation; the last one is in ``info["final_obs"]`` (rows where ``info["_final_obs"]`` is True).

Truncation: a car that has taken ``max_episode_steps`` steps without finishing is truncated.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ta_torch.envs.observe import EnvError, Observer, Starts, resolve_track
from ta_torch.errors import check_positive_int
from ta_torch.sim import N_ACTIONS, TrackSim
from ta_torch.track import Track

AUTORESET_MODES = (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP)


class RacecarVectorEnv(VectorEnv):
    """``num_envs`` independent cars on one track, stepped as one batch.

    Args:
        num_envs: cars.
        track, observation, start: as ``RacecarEnv``.
        max_episode_steps: the step limit (``truncated``); ``make_vec`` passes the registered 2000.
        autoreset_mode: ``"next_step"`` (default) or ``"same_step"`` (or the ``AutoresetMode`` itself, or its value).
        render_mode: None only (render one car with the single environment).
    """

    def __init__(self, num_envs: int, track: str | Track = "m1", observation: str = "local", start: str = "spec",
                 max_episode_steps: int = 2000, autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
                 render_mode: str | None = None):
        self.num_envs = check_positive_int("num_envs", num_envs, EnvError)
        self.max_episode_steps = check_positive_int("max_episode_steps", max_episode_steps, EnvError)
        names = {key: m for m in AUTORESET_MODES for key in (m, m.value, m.name.lower())}
        mode = names.get(autoreset_mode)
        if mode is None:
            raise EnvError(f"autoreset_mode={autoreset_mode!r} is not supported; use "
                           f"{', '.join(m.name.lower() for m in AUTORESET_MODES)} (or an AutoresetMode)")
        if render_mode is not None:
            raise EnvError("the vector racecar does not render; render one car with gymnasium.make(..., "
                           "render_mode='rgb_array')")
        self.autoreset_mode = mode
        self.metadata = {"autoreset_mode": mode, "render_modes": []}
        self.render_mode = None
        self.track = resolve_track(track)
        self.observer = Observer(self.track, observation)
        self.starts = Starts(self.track, start)
        self.sim = TrackSim(self.track)
        self.single_observation_space = self.observer.space
        self.single_action_space = spaces.Discrete(N_ACTIONS)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._generator = torch.Generator().manual_seed(0)
        n = self.num_envs
        self.state, self.tile = self.sim.start(n)
        self.steps = torch.zeros(n, dtype=torch.long)
        self._autoreset = torch.zeros(n, dtype=torch.bool)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset every car (``seed`` fixes the start states of this and every later episode)."""
        super().reset(seed=seed)
        if seed is not None:
            self._generator = torch.Generator().manual_seed(int(seed))
        self.state, self.tile = self.starts.sample(self.num_envs, self._generator)
        self.steps.zero_()
        self._autoreset.zero_()
        return self.observer(self.state, self.tile).numpy(), {}

    def _restart(self, mask: torch.Tensor) -> None:
        """New episodes for the cars in ``mask (N,)`` (each index once, so plain assignment is exact)."""
        idx = mask.nonzero().flatten()
        if len(idx):
            state, tile = self.starts.sample(len(idx), self._generator)
            self.state[idx], self.tile[idx] = state, tile
            self.steps[idx] = 0

    def step(self, actions):
        action = torch.as_tensor(np.asarray(actions, dtype=np.int64)).reshape(self.num_envs)
        out = self.sim.step(self.state, self.tile, action)  # every car, one call
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            resetting = self._autoreset
            self.state, self.tile = out.state, out.tile
            self.steps += 1
            self._restart(resetting)
            terminated = out.finished & ~resetting
            truncated = (self.steps >= self.max_episode_steps) & ~terminated & ~resetting
            reward = torch.where(resetting, 0.0, -1.0)
            self._autoreset = terminated | truncated
            infos: dict[str, Any] = {}
            obs = self.observer(self.state, self.tile).numpy()
        else:  # SAME_STEP
            self.state, self.tile = out.state, out.tile
            self.steps += 1
            terminated = out.finished
            truncated = (self.steps >= self.max_episode_steps) & ~terminated
            reward = torch.full((self.num_envs,), -1.0, dtype=torch.float64)
            done = terminated | truncated
            infos = {}
            if bool(done.any()):
                final = self.observer(self.state, self.tile).numpy()
                infos = {"final_obs": final, "_final_obs": done.numpy().copy()}
                self._restart(done)
            obs = self.observer(self.state, self.tile).numpy()
        return obs, reward.numpy(), terminated.numpy().copy(), truncated.numpy().copy(), infos
