"""The vector racecar as a Stable-Baselines3 ``VecEnv``, so that SB3 agents collect experience from N cars in one
batched step (``pip install -e ".[peers]"`` brings stable-baselines3).

SB3's ``VecEnv`` resets a finished environment in the same step and hands its last observation over in
``infos[i]["terminal_observation"]``, with ``infos[i]["TimeLimit.truncated"]`` True where the step limit cut the
episode (DQN's replay buffer and PPO then bootstrap from it instead of treating it as terminal). That is
Gymnasium's ``AutoresetMode.SAME_STEP``, which the wrapped ``RacecarVectorEnv`` runs in.

SB3 takes no Gymnasium vector environment (``gymnasium.make_vec``'s is not a ``gymnasium.Env``, and SB3 then
reports that it expected OpenAI Gym): build the SB3 one with ``sb3_vec_env``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env import VecEnv

from ta_torch.envs.observe import EnvError
from ta_torch.envs.vector import RacecarVectorEnv
from ta_torch.track import Track


class RacecarSB3VecEnv(VecEnv):
    """``RacecarVectorEnv(num_envs, autoreset_mode="same_step", **kwargs)`` behind SB3's ``VecEnv`` interface.

    ``episode_returns`` and ``episode_lengths`` collect every finished episode's return and length (for logging).
    """

    def __init__(self, num_envs: int, **kwargs):
        self.venv = RacecarVectorEnv(num_envs, autoreset_mode=AutoresetMode.SAME_STEP, **kwargs)
        super().__init__(num_envs, self.venv.single_observation_space, self.venv.single_action_space)
        self._returns = np.zeros(num_envs)
        self._lengths = np.zeros(num_envs, dtype=np.int64)
        self.episode_returns: list[float] = []
        self.episode_lengths: list[int] = []
        self.episodes_finished = 0
        self._actions = np.zeros(num_envs, dtype=np.int64)

    def reset(self):
        seed = self._seeds[0]
        obs, _ = self.venv.reset(seed=seed)
        self._reset_seeds()
        self._returns[:] = 0
        self._lengths[:] = 0
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        obs, reward, terminated, truncated, info = self.venv.step(self._actions)
        done = terminated | truncated
        self._returns += reward
        self._lengths += 1
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if done.any():
            final = info["final_obs"]
            for i in np.flatnonzero(done):  # the finished episodes of this step only
                infos[i] = {"terminal_observation": final[i], "TimeLimit.truncated": bool(truncated[i] and not terminated[i]),
                            "episode": {"r": float(self._returns[i]), "l": int(self._lengths[i])}}
            self.episode_returns += self._returns[done].tolist()
            self.episode_lengths += self._lengths[done].tolist()
            self.episodes_finished += int(terminated.sum())
            self._returns[done] = 0
            self._lengths[done] = 0
        return obs, reward.astype(np.float32), done, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self.venv, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        return [getattr(self.venv, method_name)(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None for _ in range(self.num_envs)]


def sb3_vec_env(track: str | Track = "m1", num_envs: int = 16, **kwargs) -> RacecarSB3VecEnv:
    """``num_envs`` cars on ``track`` as an SB3 ``VecEnv``, ready for ``PPO("MlpPolicy", venv)`` or
    ``VecNormalize(venv)``. ``kwargs``: ``RacecarVectorEnv``'s ``observation``, ``start``, ``max_episode_steps``."""
    if "autoreset_mode" in kwargs:
        raise EnvError("sb3_vec_env runs the same_step autoreset mode that SB3 expects; drop autoreset_mode")
    return RacecarSB3VecEnv(num_envs, track=track, **kwargs)
