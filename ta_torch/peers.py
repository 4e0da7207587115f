"""Deep RL peers: Stable-Baselines3's DQN and PPO trained through the racecar environment (the ``peer`` stage).

``SB3Agent`` is what the config group ``peer`` builds (``conf/peer/dqn.yaml``, ``ppo.yaml``): an algorithm, its
published hyper-parameters, and a budget. Training collects experience from ``n_envs`` cars of the vector
environment (``envs.sb3.RacecarSB3VecEnv``, one batched simulator step for all of them) and stops at whichever
budget runs out first: ``steps_per_tile x K`` environment steps, or ``cpu_s_per_tile x K`` seconds of process
CPU time (model construction included). Then one greedy (deterministic) lap per seed from the SPEC start state,
on the single environment ``ta_torch/Racecar-v0``, is saved as ``trajectories/<algo>-seed<s>.json`` and replayed
under the reference simulator.

The loop reads top to bottom: build the environment and the model, learn under the budget, drive the lap.
stable-baselines3 is an optional extra (``pip install -e ".[peers]"``); without it the stage stops at plan time
with a message that says so.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ta_torch.errors import ConfigError, check_positive_int
from ta_torch.track import Track

log = logging.getLogger("ta_torch")

ALGORITHMS = ("dqn", "ppo")


def require_sb3() -> None:
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        raise ConfigError("stages.peer needs stable-baselines3: pip install -e \".[peers]\"") from None


@dataclass
class SB3Agent:
    """A Stable-Baselines3 agent and its budget.

    Attributes:
        algo: ``"dqn"`` or ``"ppo"``.
        hyperparameters: keyword arguments of the SB3 constructor (``policy_kwargs`` included).
        source: where the hyper-parameters come from.
        n_envs: cars collecting experience at once.
        normalize: wrap the cars in SB3's ``VecNormalize`` (observations and rewards), as rl-baselines3-zoo's
            ``normalize: true`` does; the greedy lap reads observations through the same statistics.
        observation: ``"local"`` or ``"global"`` (``envs.observe``).
        start: ``"uniform"`` (exploring starts over the track) or ``"spec"`` for training episodes; the greedy
            lap always starts from the SPEC start state.
        train_max_episode_steps: the training episodes' step limit (truncated, bootstrapped by SB3).
        steps_per_tile, cpu_s_per_tile: the budget, times the track's tile count K.
        n_seeds: trainings, with seeds ``seed, seed + 1, ...``, each under the full budget with its own greedy lap
            (a learning result is a distribution).
        seed: the first seed: SB3's (networks, exploration) and the training starts'.
        log_every: environment steps between learning-curve points.
    """

    algo: str
    hyperparameters: dict = field(default_factory=dict)
    source: str = ""
    n_envs: int = 1
    normalize: bool = False
    observation: str = "local"
    start: str = "uniform"
    train_max_episode_steps: int = 500
    steps_per_tile: int = 100_000
    cpu_s_per_tile: float = 4.5
    n_seeds: int = 1
    seed: int = 0
    log_every: int = 10_000

    def __post_init__(self):
        if self.algo not in ALGORITHMS:
            raise ConfigError(f"peer.algo={self.algo!r} is unknown; choose one of {', '.join(ALGORITHMS)}")
        for key in ("n_envs", "train_max_episode_steps", "steps_per_tile", "n_seeds", "log_every"):
            check_positive_int(f"peer.{key}", getattr(self, key))
        if not self.cpu_s_per_tile > 0:
            raise ConfigError(f"peer.cpu_s_per_tile must be > 0 seconds; got {self.cpu_s_per_tile!r}")
        from ta_torch.envs.observe import OBSERVATIONS, STARTS

        for key, choices in (("observation", OBSERVATIONS), ("start", STARTS)):
            if getattr(self, key) not in choices:
                raise ConfigError(f"peer.{key}={getattr(self, key)!r} is unknown; choose one of {', '.join(choices)}")
        require_sb3()
        self.hyperparameters = dict(self.hyperparameters)

    def describe(self) -> dict:
        return asdict(self)

    def budget(self, track: Track) -> dict:
        """The track's budget: environment steps and CPU seconds (both scale with its tile count)."""
        return {"env_steps": self.steps_per_tile * track.n_tiles, "cpu_s": self.cpu_s_per_tile * track.n_tiles}


def budget_callback(cpu0: float, cpu_s: float, venv, log_fn, log_every: int):
    """An SB3 callback that stops learning once ``cpu_s`` seconds of process CPU have passed since ``cpu0``, and
    logs the learning curve (mean length of the last 100 episodes, episodes finished) every ``log_every`` steps."""
    from stable_baselines3.common.callbacks import BaseCallback

    class CPUBudget(BaseCallback):
        def __init__(self):
            super().__init__()
            self.out_of_cpu = False
            self.next_log = log_every

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next_log:
                self.next_log += log_every
                if venv.episode_lengths:
                    log_fn("episode_length", float(np.mean(venv.episode_lengths[-100:])), self.num_timesteps)
                log_fn("episodes_finished", venv.episodes_finished, self.num_timesteps)
            if time.process_time() - cpu0 >= cpu_s:
                self.out_of_cpu = True
                return False
            return True

    return CPUBudget()


def _model(agent: SB3Agent, env, seed: int):
    from stable_baselines3 import DQN, PPO

    algo = {"dqn": DQN, "ppo": PPO}[agent.algo]
    params = dict(agent.hyperparameters)
    policy_kwargs = params.pop("policy_kwargs", None)
    if policy_kwargs is not None:
        policy_kwargs = dict(policy_kwargs)
        if "net_arch" in policy_kwargs:
            policy_kwargs["net_arch"] = list(policy_kwargs["net_arch"])
    return algo("MlpPolicy", env, seed=seed, device="cpu", verbose=0, policy_kwargs=policy_kwargs, **params)


def action_scores(model, obs: np.ndarray) -> torch.Tensor:
    """``(9,)`` what the trained network prefers at ``obs`` (higher is better): DQN's Q-values, PPO's logits."""
    obs_t, _ = model.policy.obs_to_tensor(obs)
    with torch.no_grad():
        if hasattr(model, "q_net"):
            return model.q_net(obs_t)[0]
        return model.policy.get_distribution(obs_t).distribution.logits[0]


def greedy_lap(model, track: Track, observation: str, max_steps: int, policy: str, normalizer=None,
               never_stall: bool = True):
    """One deterministic lap of ``model`` from the SPEC start state on ``ta_torch/Racecar-v0`` (a loop over time).

    ``never_stall=True`` applies the rule every greedy policy of this project follows (``domain.stall_mask``): a
    stopped car may not stay stopped, nor speed up straight into a wall; among the other actions it takes the one
    the network scores highest. ``never_stall=False`` is SB3's own ``model.predict(obs, deterministic=True)``.
    A lap that comes back to a state it was in loops forever and stops there, not finished.
    """
    import gymnasium as gym

    from ta_torch.domain import stall_mask
    from ta_torch.envs import RACECAR_ID

    env = gym.make(RACECAR_ID, track=track, observation=observation, start="spec", max_episode_steps=max_steps)
    car = env.unwrapped
    obs, _ = env.reset(seed=0)
    done = False
    seen_states = set()
    while not done:
        # a deterministic policy on deterministic dynamics that meets a state again loops forever: stop there (the
        # lap is not finished either way, and a stall at the start would otherwise take the whole step limit)
        key = (*car.state[0].tolist(), int(car.tile[0]))
        if key in seen_states:
            break
        seen_states.add(key)
        seen = normalizer.normalize_obs(obs[None])[0] if normalizer is not None else obs
        if never_stall:
            excluded = stall_mask(car.state[:, 3], car.sim.crash_ahead(car.state, car.tile))[0]
            action = int(action_scores(model, seen).masked_fill(excluded, -float("inf")).argmax())
        else:
            action = int(model.predict(seen, deterministic=True)[0])
        obs, _, terminated, truncated, _ = env.step(action)
        done = terminated or truncated
    lap = car.lap(policy)
    env.close()
    return lap


def train(agent: SB3Agent, track: Track, seed: int, log_fn=lambda tag, value, step: None) -> tuple[Any, Any, dict]:
    """Train ``agent`` on ``track`` with ``seed`` under its budget; returns ``(model, normalizer or None, stats)``."""
    from ta_torch.envs.sb3 import RacecarSB3VecEnv

    budget = agent.budget(track)
    torch.manual_seed(seed)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    venv = RacecarSB3VecEnv(agent.n_envs, track=track, observation=agent.observation, start=agent.start,
                            max_episode_steps=agent.train_max_episode_steps)
    venv.seed(seed)
    env = venv
    if agent.normalize:
        from stable_baselines3.common.vec_env import VecNormalize

        env = VecNormalize(venv, gamma=agent.hyperparameters.get("gamma", 0.99))
    model = _model(agent, env, seed)
    callback = budget_callback(cpu0, budget["cpu_s"], venv, log_fn, agent.log_every)
    model.learn(total_timesteps=budget["env_steps"], callback=callback)
    stats = {
        "seed": seed, "cpu_s": time.process_time() - cpu0, "wall_s": time.perf_counter() - wall0,
        "env_steps": int(model.num_timesteps), "episodes": len(venv.episode_lengths),
        "episodes_finished": venv.episodes_finished, "stopped_by": "cpu_s" if callback.out_of_cpu else "env_steps",
    }
    normalizer = env if agent.normalize else None
    if normalizer is not None:
        normalizer.training = False
    return model, normalizer, stats


def run_peer(agent: SB3Agent, track: Track, out_dir: Path, max_steps: int, log_fn=lambda tag, value, step: None
             ) -> dict:
    """Train each seed, drive its greedy lap, save and replay the trajectory (``trajectories/<algo>-seed<s>.json``).

    The lap follows the project's never-stall rule (``greedy_lap``); ``trajectories/<algo>-seed<s>-predict.json``
    is SB3's plain deterministic ``predict`` from the same state, reported beside it.

    Returns the ``peer`` entry of ``results.json``: ``runs`` (one per seed: ``seed``, ``steps`` (null unless
    finished), ``finished``, ``cpu_s``, ``wall_s``, ``env_steps``, ``episodes``, ``episodes_finished``,
    ``stopped_by``, ``replay`` (null when the lap replays under the reference, else the first mismatch),
    ``predict`` (``steps``, ``finished``, ``replay`` of the plain ``predict`` lap)), and over
    the seeds: ``laps_finished``, ``finished`` (every lap), ``steps`` (their mean when every lap finished, else
    null), ``cpu_s`` and ``env_steps`` (means per seed), ``budget`` and the agent's ``config``.
    """
    from ta_torch.reference import replay_trajectory

    start = (track.start.x, track.start.y, math.degrees(track.start.heading))
    runs = []
    for seed in range(agent.seed, agent.seed + agent.n_seeds):
        model, normalizer, stats = train(agent, track, seed,
                                         lambda tag, v, s, seed=seed: log_fn(f"{agent.algo}/seed{seed}/{tag}", v, s))
        laps = {}
        for suffix, never_stall in (("", True), ("-predict", False)):
            lap = greedy_lap(model, track, agent.observation, max_steps, agent.algo, normalizer, never_stall)
            lap.save(Path(out_dir) / "trajectories" / f"{agent.algo}-seed{seed}{suffix}.json")
            mismatch = replay_trajectory(lap.to_json(), start=start)
            laps[suffix] = (lap, None if mismatch is None else f"step {mismatch.step}: {mismatch.reason}")
        (lap, replay), (plain, plain_replay) = laps[""], laps["-predict"]
        log.info("peer %s seed %d: %s (SB3 predict: %s) after %d environment steps, %.1f s CPU (stopped by %s)",
                 agent.algo, seed, f"{lap.steps} steps" if lap.finished else "not finished",
                 f"{plain.steps} steps" if plain.finished else "not finished", stats["env_steps"], stats["cpu_s"],
                 stats["stopped_by"])
        runs.append({**stats, "steps": lap.steps, "finished": lap.finished, "replay": replay,
                     "predict": {"steps": plain.steps, "finished": plain.finished, "replay": plain_replay}})
    finished = [r for r in runs if r["finished"]]
    return {
        "agent": agent.algo, "runs": runs, "laps_finished": len(finished), "finished": len(finished) == len(runs),
        "steps": float(np.mean([r["steps"] for r in runs])) if len(finished) == len(runs) else None,
        "cpu_s": float(np.mean([r["cpu_s"] for r in runs])), "wall_s": float(np.mean([r["wall_s"] for r in runs])),
        "env_steps": float(np.mean([r["env_steps"] for r in runs])), "budget": agent.budget(track),
        "config": agent.describe(),
    }
