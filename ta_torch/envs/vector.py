"""``make_vec("ta_torch/Racecar-v0", num_envs=N, vectorization_mode="vector_entry_point")``: N cars, one batch.

Every ``step`` moves every car with ONE ``TrackSim.step`` call (no loop over cars) and computes every observation
in one batched call; the whole batch lives in ``(N, 4)`` float64 states and ``(N,)`` tiles, and finished cars are
reset with a mask (the pattern of Gymnasium's vectorised CartPole).

Autoreset (``metadata["autoreset_mode"]``, Gymnasium 1.x):
- ``AutoresetMode.NEXT_STEP`` (the default, Gymnasium's own default): the step that terminates or truncates a car
  returns its last observation; the car's NEXT step ignores its action, resets it and returns the first
  observation of a new episode with reward 0 and ``terminated = truncated = False``.
- ``AutoresetMode.SAME_STEP``: the terminating step resets the car at once and returns the new episode's first
  observation; the last one is in ``info["final_obs"]`` and its step info in ``info["final_info"]`` (cars where
  ``info["_final_obs"]`` is True).

``reset(options={"reset_mask": mask})`` resets only the cars in ``mask``. ``info`` (keys, ``_key`` masks, dtypes,
values) and rewards (float64) are those of ``gymnasium.vector.SyncVectorEnv`` over as many
``gymnasium.make("ta_torch/Racecar-v0")`` environments with the same autoreset mode.

Truncation: a car that has taken ``max_episode_steps`` steps is truncated, on a finishing step too (then both
flags are True, as Gymnasium's ``TimeLimit`` has it).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ta_torch.envs.observe import EnvError, Observer, Starts, resolve_track, torch_generator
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
        self._generator: torch.Generator | None = None  # the first reset seeds it (from entropy when unseeded)
        n = self.num_envs
        self.state, self.tile = self.sim.start(n)
        self.steps = torch.zeros(n, dtype=torch.long)
        self._autoreset = torch.zeros(n, dtype=torch.bool)
        self._all = np.ones(n, dtype=np.bool_)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset every car, or with ``options={"reset_mask": mask}`` (a ``(N,)`` bool array with a True) only the
        cars where ``mask`` is True; the others keep their state, step count and pending autoreset.

        ``seed`` fixes the start states of this and every later episode; without one, the first reset draws a
        seed from the operating system's entropy (``np_random``) and later ones carry on from it.
        ``info``: ``tile (N,) int64`` with its mask ``_tile`` (the reset cars), as ``SyncVectorEnv`` gives it.
        """
        super().reset(seed=seed)
        if seed is not None:
            self._generator = torch.Generator().manual_seed(int(seed))
        elif self._generator is None:
            self._generator = torch_generator(self.np_random)
        mask = self._reset_mask(options)
        reset = torch.from_numpy(mask)
        self._restart(reset)
        self._autoreset[reset] = False
        tile = np.where(mask, self.tile.numpy(), 0)
        return self.observer(self.state, self.tile).numpy(), {"tile": tile, "_tile": mask.copy()}

    def _reset_mask(self, options: dict[str, Any] | None) -> np.ndarray:
        """``options["reset_mask"]`` checked as ``SyncVectorEnv`` checks it (every car when absent)."""
        if not options or "reset_mask" not in options:
            return self._all.copy()
        mask = options["reset_mask"]
        if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_ or mask.shape != (self.num_envs,):
            got = (f"an array of dtype {mask.dtype} and shape {mask.shape}" if isinstance(mask, np.ndarray)
                   else type(mask).__name__)
            raise EnvError(f"options['reset_mask'] must be a numpy bool array of shape ({self.num_envs},); got {got}")
        if not mask.any():
            raise EnvError("options['reset_mask'] resets no car; it needs at least one True")
        return mask.copy()

    def _restart(self, mask: torch.Tensor) -> None:
        """New episodes for the cars in ``mask (N,)`` (each index once, so plain assignment is exact)."""
        if self._generator is None:  # stepped before any reset
            self._generator = torch_generator(self.np_random)
        idx = mask.nonzero().flatten()
        if len(idx):
            state, tile = self.starts.sample(len(idx), self._generator)
            self.state[idx], self.tile[idx] = state, tile
            self.steps[idx] = 0

    @staticmethod
    def _step_info(mask: np.ndarray, tile: np.ndarray, crashed: np.ndarray, finished: np.ndarray) -> dict:
        """The single environment's step ``info`` of the cars in ``mask`` as ``SyncVectorEnv`` batches it: every
        key with its ``_key`` mask, zero (False) where the mask is False."""
        return {"tile": np.where(mask, tile, 0), "_tile": mask.copy(),
                "crashed": crashed & mask, "_crashed": mask.copy(),
                "finished": finished & mask, "_finished": mask.copy()}

    def step(self, actions):
        """Step every car; ``info`` is ``SyncVectorEnv``'s over the single environment: ``tile (N,) int64`` (after
        any reset), and ``crashed``, ``finished`` (bool) for the cars that moved, each with its ``_key`` mask;
        in ``same_step`` mode ``final_obs`` (an object array: each finished car's last observation, None
        elsewhere) and ``final_info`` (the finished cars' ``tile``, ``crashed``, ``finished``) with their masks.
        A key no car has this step is absent. Rewards are float64."""
        action = torch.as_tensor(np.asarray(actions, dtype=np.int64)).reshape(self.num_envs)
        out = self.sim.step(self.state, self.tile, action)  # every car, one call
        crashed, finished = out.crashed.numpy(), out.finished.numpy()
        self.state, self.tile = out.state, out.tile
        self.steps += 1
        infos: dict[str, Any] = {}
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            resetting = self._autoreset
            self._restart(resetting)
            terminated = out.finished & ~resetting
            truncated = (self.steps >= self.max_episode_steps) & ~resetting  # TimeLimit: also on a finishing step
            reward = np.where(resetting.numpy(), 0.0, -1.0)
            self._autoreset = terminated | truncated
            moved = ~resetting.numpy()
        else:  # SAME_STEP
            terminated = out.finished
            truncated = self.steps >= self.max_episode_steps
            reward = np.full(self.num_envs, -1.0)
            done = terminated | truncated
            moved = ~done.numpy()
            if bool(done.any()):
                mask = done.numpy().copy()
                final = self.observer(self.state, self.tile).numpy()
                final_obs = np.full(self.num_envs, None, dtype=object)
                for i in np.flatnonzero(mask):  # an object array holds one row per finished car
                    final_obs[i] = final[i]
                infos = {"final_obs": final_obs, "_final_obs": mask,
                         "final_info": self._step_info(mask, self.tile.numpy(), crashed, finished),
                         "_final_info": mask.copy()}
                self._restart(done)
        infos["tile"], infos["_tile"] = self.tile.numpy().copy(), self._all.copy()
        if moved.any():
            step = self._step_info(moved, self.tile.numpy(), crashed, finished)
            infos.update((k, v) for k, v in step.items() if k not in ("tile", "_tile"))
        obs = self.observer(self.state, self.tile).numpy()
        return obs, reward, terminated.numpy().copy(), truncated.numpy().copy(), infos
