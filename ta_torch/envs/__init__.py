"""Gymnasium environments of the racecar; importing this package registers them.

- ``ta_torch/Racecar-v0``: one car (``racecar.RacecarEnv``), and with ``gymnasium.make_vec(...,
  vectorization_mode="vector_entry_point")`` N cars in one batch (``vector.RacecarVectorEnv``);
- ``ta_torch/RacecarOptions-v0``: the abstract MDP, one step per option of a loaded library
  (``options_env.RacecarOptionsEnv``).

Gymnasium 1.x has no plugin entry points (they were removed in 1.0), so register by importing this package, or
name it in the id, which makes Gymnasium import it: ``gymnasium.make("ta_torch.envs:ta_torch/Racecar-v0")``.

``sb3_vec_env(track, num_envs, ...)`` builds the vector racecar as a Stable-Baselines3 ``VecEnv`` (``envs.sb3``;
SB3 does not take ``gymnasium.make_vec``'s environment).
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

RACECAR_ID = "ta_torch/Racecar-v0"
OPTIONS_ID = "ta_torch/RacecarOptions-v0"
MAX_EPISODE_STEPS = 2000  # the greedy lap's limit (eval.max_steps)

if RACECAR_ID not in registry:
    register(id=RACECAR_ID, entry_point="ta_torch.envs.racecar:RacecarEnv",
             vector_entry_point="ta_torch.envs.vector:RacecarVectorEnv", max_episode_steps=MAX_EPISODE_STEPS)
if OPTIONS_ID not in registry:
    register(id=OPTIONS_ID, entry_point="ta_torch.envs.options_env:RacecarOptionsEnv")


def sb3_vec_env(track="m1", num_envs: int = 16, **kwargs):
    """``num_envs`` cars on ``track`` as a Stable-Baselines3 ``VecEnv`` (``envs.sb3.sb3_vec_env``; imports SB3).

    ``kwargs``: ``observation``, ``start``, ``max_episode_steps`` of ``vector.RacecarVectorEnv``."""
    try:
        from ta_torch.envs.sb3 import sb3_vec_env as build
    except ModuleNotFoundError as err:
        if err.name != "stable_baselines3":
            raise
        from ta_torch.envs.observe import EnvError

        raise EnvError('sb3_vec_env needs stable-baselines3: pip install -e ".[peers]"') from err
    return build(track, num_envs, **kwargs)


__all__ = ["MAX_EPISODE_STEPS", "OPTIONS_ID", "RACECAR_ID", "sb3_vec_env"]
