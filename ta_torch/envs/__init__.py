"""Gymnasium environments of the racecar; importing this package registers them.

- ``ta_torch/Racecar-v0``: one car (``racecar.RacecarEnv``), and with ``gymnasium.make_vec(...,
  vectorization_mode="vector_entry_point")`` N cars in one batch (``vector.RacecarVectorEnv``);
- ``ta_torch/RacecarOptions-v0``: the abstract MDP, one step per option of a loaded library
  (``options_env.RacecarOptionsEnv``).

Gymnasium 1.x has no plugin entry points (they were removed in 1.0), so register by importing this package, or
name it in the id, which makes Gymnasium import it: ``gymnasium.make("ta_torch.envs:ta_torch/Racecar-v0")``.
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

__all__ = ["MAX_EPISODE_STEPS", "OPTIONS_ID", "RACECAR_ID"]
