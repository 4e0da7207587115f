"""The Gymnasium environments: the single car, the vector environment (autoreset, one batched step), the options
environment; every exported episode is checked against the scalar reference simulator."""

from __future__ import annotations

import math
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode, VectorEnv
from libraries import random_library
from reference_sim import RefTrack, inside, replay_trajectory

import ta_torch.envs  # noqa: F401 - registers the environments
from ta_torch.envs import OPTIONS_ID, RACECAR_ID
from ta_torch.envs.observe import LOCAL_SIZE, EnvError, Observer, Starts
from ta_torch.envs.vector import RacecarVectorEnv
from ta_torch.library import save_library
from ta_torch.partition import Partition
from ta_torch.sim import TrackSim
from ta_torch.track import make_track

SPEED_UP, KEEP = 5, 4  # actions: straight on faster; straight on at the same speed


def _no_warnings(fn, *args, **kwargs):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = fn(*args, **kwargs)
    assert not caught, [str(w.message) for w in caught]
    return out


@pytest.mark.parametrize("observation", ["local", "global"])
@pytest.mark.parametrize("start", ["spec", "uniform"])
def test_check_env_passes_on_both_observation_kinds(observation, start):
    env = gym.make(RACECAR_ID, track="SSLSSRSS", observation=observation, start=start, render_mode="rgb_array")
    _no_warnings(check_env, env.unwrapped)  # the checker's own warnings fail the test too
    assert env.action_space == gym.spaces.Discrete(9)
    assert env.observation_space.shape == ((LOCAL_SIZE,) if observation == "local" else (5,))
    assert env.spec.max_episode_steps == 2000


def test_registration_by_module_name_in_a_fresh_interpreter():
    code = ("import gymnasium as gym; env = gym.make('ta_torch.envs:ta_torch/Racecar-v0', track='m1'); "
            "print(env.unwrapped.track.tiles)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=300)
    assert out.stdout.strip() == "SSSLSSSS"


def test_an_episode_rewards_terminates_at_the_finish_and_replays():
    env = gym.make(RACECAR_ID, track="SSS")
    obs, info = env.reset(seed=0)
    assert info["tile"] == 0 and obs.dtype == np.float32
    rewards, terminated = [], False
    for action in [SPEED_UP] * 4 + [KEEP] * 20:  # 0.05, 0.15, 0.35, 0.65, 1.05, ... 3.05 m crosses the finish
        obs, reward, terminated, truncated, info = env.step(action)
        rewards.append(reward)
        if terminated:
            break
    assert terminated and not truncated and info["finished"] and rewards == [-1.0] * 9
    lap = env.unwrapped.lap("scripted").to_json()
    assert lap["finished"] and lap["steps"] == 9 and lap["states"][-1][4] == 2
    assert replay_trajectory(lap) is None


def test_a_random_episode_is_truncated_at_the_step_limit_and_replays():
    env = gym.make(RACECAR_ID, track="m2", observation="global", max_episode_steps=300)
    env.reset(seed=3)
    env.action_space.seed(3)
    for t in range(300):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        assert not terminated
        if truncated:
            break
    assert truncated and t == 299
    lap = env.unwrapped.lap("random").to_json()
    assert not lap["finished"] and lap["steps"] is None and len(lap["actions"]) == 300
    assert replay_trajectory(lap) is None


def test_reset_with_a_seed_is_reproducible_and_uniform_starts_lie_inside_their_tiles():
    env = gym.make(RACECAR_ID, track="SSLSSRSS", start="uniform", observation="global")
    first = [env.reset(seed=s)[0] for s in (1, 2)]
    again = [env.reset(seed=s)[0] for s in (1, 2)]
    assert all(np.array_equal(a, b) for a, b in zip(first, again)) and not np.array_equal(*first)
    tiles = "SSLSSRSS"
    starts = Starts(make_track(tiles), "uniform")
    state, tile = starts.sample(2000, torch.Generator().manual_seed(0))
    ref = RefTrack(tiles)
    for (x, y, h, v), k in zip(state.tolist(), tile.tolist()):
        assert inside(tiles[k], *ref.to_local(k, x, y)), (x, y, k)
        assert v in (0.0, 0.1, 0.2, 0.3, 0.4) and abs(h / math.radians(10) - round(h / math.radians(10))) < 1e-9
    assert set(tile.tolist()) == set(range(len(tiles)))


def test_local_observation_depends_on_the_tile_type_not_on_where_it_lies():
    # tiles 1 and 5 are straights followed by a straight; tile 2 is a left turn and tile 6 a right turn whose
    # mirrored frame is a left one: the same option-frame state reads the same features but for the type flags.
    track = make_track("SSLSSSRS")
    observer = Observer(track, "local")
    frames = observer.frames
    local = torch.tensor([[0.3, 0.1, math.radians(20), 0.2], [0.6, 0.9, math.radians(50), 0.3]], dtype=torch.float64)
    for a, b in ((1, 4), (2, 6)):
        tiles = torch.tensor([a, b])
        both = observer(frames.to_world(local[[0, 0]] if a == 1 else local[[1, 1]], tiles), tiles)
        assert torch.allclose(both[0, :9], both[1, :9], atol=1e-6)
    start, tile0 = TrackSim(track).start(1)
    obs = observer(start, tile0)[0]
    # at the start: x = 0.05 -> -0.95, y = 0 -> -0.5, heading 0, at rest, on the centre line, progress 0.05
    expected = [-0.95, -0.5, 1.0, 0.0, 0.0, 0.0, 0.05, 1.0, 0.0, 1, 0, 0, 1, 0, 0, 0]
    assert torch.allclose(obs, torch.tensor(expected), atol=1e-6)
    # in a turn: on the centre line (radius 1.5) halfway round, heading along it
    half = torch.tensor([[1.5 * math.sin(math.pi / 4), 1.5 - 1.5 * math.cos(math.pi / 4), math.radians(40), 0.1]],
                        dtype=torch.float64)
    feats = observer(frames.to_world(half, torch.tensor([2])), torch.tensor([2]))[0]
    assert abs(feats[5]) < 1e-6 and abs(feats[6] - 0.5) < 1e-6 and abs(feats[8] - math.sin(math.radians(-5))) < 1e-6
    assert feats[9:].tolist() == [0, 1, 0, 1, 0, 0, 0]
    last = observer(start, torch.tensor([track.n_tiles - 1]))[0]
    assert last[12:].tolist() == [0, 0, 0, 1]  # after the last tile: the finish line


def test_bad_arguments_name_the_argument():
    with pytest.raises(EnvError, match="observation='pixels' is unknown; choose one of local, global"):
        gym.make(RACECAR_ID, observation="pixels")
    with pytest.raises(EnvError, match="start='middle' is unknown"):
        gym.make(RACECAR_ID, start="middle")
    with pytest.raises(ValueError, match="tile 2 is 'X'"):
        gym.make(RACECAR_ID, track="SSX")
    with pytest.raises(EnvError, match="autoreset_mode"):
        RacecarVectorEnv(4, autoreset_mode="disabled")


@pytest.mark.parametrize("make", [lambda track: gym.make(RACECAR_ID, track=track),
                                  lambda track: RacecarVectorEnv(2, track=track)], ids=["single", "vector"])
def test_an_unknown_track_name_says_which_names_exist(make):
    for name in ("mX", "m5", "random"):
        with pytest.raises(EnvError, match=rf"unknown track name '{name}'; standard tracks are m1, m2, m3, m4, or "
                                           r"pass a tile string like 'SSLS'"):
            make(name)
    assert make("m2").unwrapped.track.tiles == "SSSLSSRSSSSRSSLSSS"


# ---- the vector environment ----

def test_make_vec_returns_the_batched_vector_env_with_its_autoreset_mode():
    env = _no_warnings(gym.make_vec, RACECAR_ID, num_envs=4096, vectorization_mode="vector_entry_point", track="m4")
    assert isinstance(env.unwrapped, RacecarVectorEnv) and isinstance(env, VectorEnv)
    assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP and env.num_envs == 4096
    obs, _ = env.reset(seed=0)
    assert obs.shape == (4096, LOCAL_SIZE) and obs.dtype == np.float32 and obs in env.observation_space
    calls = []
    sim_step = env.unwrapped.sim.step
    env.unwrapped.sim.step = lambda *args: calls.append(len(args[0])) or sim_step(*args)
    obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
    assert calls == [4096]  # every car in one simulator call
    assert reward.shape == (4096,) and (reward == -1).all() and not terminated.any() and not truncated.any()


def _scripted_actions(n: int, t: int) -> np.ndarray:
    """Cars of even index speed up straight on (they finish track ``S`` at step 4); odd ones keep still."""
    return np.where(np.arange(n) % 2 == 0, SPEED_UP if t < 4 else KEEP, KEEP)


def test_next_step_autoreset_resets_a_car_on_the_step_after_it_terminated_or_truncated():
    n = 6
    env = gym.make_vec(RACECAR_ID, num_envs=n, vectorization_mode="vector_entry_point", track="S",
                       observation="global", max_episode_steps=6)
    first, _ = env.reset(seed=0)
    even = np.arange(n) % 2 == 0
    log = [env.step(_scripted_actions(n, t)) for t in range(8)]
    terminated = np.array([step[2] for step in log])
    truncated = np.array([step[3] for step in log])
    reward = np.array([step[1] for step in log])
    # the even cars finish on step 4 (index 3), and the step after resets them: reward 0, the start observation
    assert terminated[3][even].all() and not terminated[3][~even].any() and terminated.sum() == even.sum()
    assert (reward[4][even] == 0).all() and np.array_equal(log[4][0][even], first[even])
    assert not terminated[4].any() and not truncated[4][even].any()
    # the odd cars never move: truncated at their 6th step (index 5), reset on the next
    assert truncated[5][~even].all() and not truncated[5][even].any() and truncated.sum() == (~even).sum()
    assert (reward[6][~even] == 0).all() and np.array_equal(log[6][0][~even], first[~even])
    assert (reward[:3] == -1).all() and (reward[5][even] == -1).all()  # the new episodes run on


def test_same_step_autoreset_returns_the_final_observation_in_info():
    n = 4
    env = RacecarVectorEnv(n, track="S", observation="global", autoreset_mode="same_step", max_episode_steps=50)
    assert env.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    first, _ = env.reset(seed=0)
    for t in range(4):
        obs, reward, terminated, _, info = env.step(_scripted_actions(n, t))
    even = np.arange(n) % 2 == 0
    assert terminated[even].all() and (reward == -1).all()
    assert np.array_equal(info["_final_obs"], even)
    assert all(info["final_obs"][i][0] > 1.0 for i in (0, 2))  # the last observation: past the finish line
    assert info["final_obs"][1] is None and np.array_equal(info["final_info"]["finished"], even)
    assert np.array_equal(obs[even], first[even])  # already reset


def test_vector_env_cars_match_the_single_env_step_for_step():
    n, steps = 8, 60
    vec = gym.make_vec(RACECAR_ID, num_envs=n, vectorization_mode="vector_entry_point", track="SSLSSRSS",
                       start="uniform")
    vec_obs, _ = vec.reset(seed=5)
    state, tile = vec.unwrapped.state.clone(), vec.unwrapped.tile.clone()
    gen = np.random.default_rng(0)
    actions = gen.integers(0, 9, (steps, n))
    singles = []
    for i in range(n):  # the single environment, started where each vector car started
        env = gym.make(RACECAR_ID, track="SSLSSRSS").unwrapped
        env.reset(seed=0)
        env.state, env.tile = state[i:i + 1].clone(), tile[i:i + 1].clone()
        singles.append(env)
    for t in range(steps):
        vec_obs, _, terminated, truncated, _ = vec.step(actions[t])
        if terminated.any() or truncated.any():
            break
        for i, env in enumerate(singles):
            obs, *_ = env.step(actions[t, i])
            assert np.array_equal(obs, vec_obs[i]), (t, i)


# ---- the options environment ----

def test_options_env_needs_a_library_and_says_how_to_get_one(tmp_path):
    with pytest.raises(EnvError, match=r"needs an option library: pass library=<path>.*learn_tiny=True"):
        gym.make(OPTIONS_ID, track="m1")
    with pytest.raises(EnvError, match="is not a file"):
        gym.make(OPTIONS_ID, track="m1", library=tmp_path / "missing.safetensors")


def test_options_env_loads_a_library_file_and_passes_check_env(tmp_path):
    path = tmp_path / "lib.safetensors"
    save_library(random_library(Partition(3, 1, 1)), path)
    env = gym.make(OPTIONS_ID, track="SSLS", library=path, option_step_limit=20)
    assert env.action_space == gym.spaces.Discrete(3)
    _no_warnings(check_env, env.unwrapped, skip_render_check=True)


@pytest.fixture
def one_thread():
    """Value iteration's sparse products spin on a busy 2-core machine with 2 threads: learn on one."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_options_env_episode_costs_the_car_steps_and_reaches_the_finish(one_thread):
    env = gym.make(OPTIONS_ID, track="SSLSSRSS", learn_tiny=True)
    obs, _ = env.reset(seed=0)
    assert obs["tile"] == 0 and obs["cell"] == 0 and obs["state"].shape == (LOCAL_SIZE,)
    total, steps, tiles = 0.0, 0, [0]
    for _ in range(100):
        obs, reward, terminated, truncated, info = env.step(1)  # the middle goal cell, in every tile
        total += reward
        steps += info["steps"]
        assert reward == -info["steps"] and info["steps"] >= 1 and 0 <= obs["cell"] < 3
        tiles.append(obs["tile"])
        if terminated or truncated:
            break
    assert terminated and obs["tile"] == 7 and total == -steps
    assert tiles == sorted(tiles)  # cars only move forward


# ---- the vector environment against gymnasium.vector.SyncVectorEnv over the single one ----

N_REF = 4


def _ref_actions(t: int) -> np.ndarray:
    """Car 0 speeds up straight on (finishes track ``S`` at its 4th step), car 1 stands still (truncated), car 2
    turns left while speeding up (crashes into the wall at its 5th step), car 3 goes on at 0.3 m per step (finishes
    at its 5th)."""
    return np.array([SPEED_UP if t % 8 < 4 else KEEP, KEEP, 8, SPEED_UP if t % 8 < 3 else KEEP])


def _assert_same_info(got: dict, want: dict, where) -> None:
    """Equal keys, and every value of the same type, dtype and content (``final_obs``: arrays or None)."""
    assert sorted(got) == sorted(want), where
    for key, value in want.items():
        if isinstance(value, dict):
            _assert_same_info(got[key], value, (where, key))
            continue
        assert type(got[key]) is type(value) and got[key].dtype == value.dtype, (where, key, got[key], value)
        if value.dtype == object:
            assert all((a is None and b is None) or np.array_equal(a, b) for a, b in zip(got[key], value)), where
        else:
            assert np.array_equal(got[key], value), (where, key, got[key], value)


def _reference_pair(mode: AutoresetMode, max_steps: int, n: int = N_REF):
    from gymnasium.vector import SyncVectorEnv

    def one():
        return gym.make(RACECAR_ID, track="S", observation="global", max_episode_steps=max_steps)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # track S's tile-index bounds are equal, which the passive checker notes
        sync = SyncVectorEnv([one] * n, autoreset_mode=mode)
    return sync, RacecarVectorEnv(n, track="S", observation="global", max_episode_steps=max_steps,
                                  autoreset_mode=mode)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize("max_steps", [4, 6])  # 4: the finishing step is the last one, every car is done at once
def test_vector_env_steps_and_infos_equal_sync_vector_env_over_the_single_env(mode, max_steps):
    sync, vec = _reference_pair(mode, max_steps)
    for where, (a, b) in (("reset", (sync.reset(seed=0), vec.reset(seed=0))),):
        assert np.array_equal(a[0], b[0]) and _assert_same_info(b[1], a[1], where) is None
    seen = set()
    for t in range(12):
        want, got = sync.step(_ref_actions(t)), vec.step(_ref_actions(t))
        for k in range(4):  # obs, reward, terminated, truncated: values and dtypes
            assert got[k].dtype == want[k].dtype and np.array_equal(got[k], want[k]), (t, k, got[k], want[k])
        _assert_same_info(got[4], want[4], t)
        info = want[4]
        for part in (info, info.get("final_info", {})):
            seen |= {name for name in ("crashed", "finished") if part.get(name, np.zeros(1, bool)).any()}
        seen |= {"final_info"} & set(info) | ({"autoreset"} if (want[1] == 0).any() else set())
        seen |= {"no crashed key"} if "crashed" not in info else set()
    expected = {"finished", "autoreset" if mode == AutoresetMode.NEXT_STEP else "final_info"}
    expected |= {"crashed"} if max_steps == 6 else {"no crashed key"}  # 4: car 2 is cut off before it crashes
    assert expected <= seen, seen  # the cases did happen
    mask = np.array([True, False, True, False])
    want, got = sync.reset(options={"reset_mask": mask.copy()}), vec.reset(options={"reset_mask": mask.copy()})
    assert np.array_equal(got[0], want[0])
    _assert_same_info(got[1], want[1], "reset_mask")
    for t in range(3):
        want, got = sync.step(_ref_actions(t)), vec.step(_ref_actions(t))
        assert all(np.array_equal(g, w) for g, w in zip(got[:4], want[:4])), t
        _assert_same_info(got[4], want[4], ("after reset_mask", t))


@pytest.mark.parametrize("mode", ["next_step", "same_step"])
def test_reset_mask_resets_only_the_masked_cars(mode):
    n = 6
    env = RacecarVectorEnv(n, track="SSLS", observation="global", start="uniform", autoreset_mode=mode,
                           max_episode_steps=3)
    env.reset(seed=1)
    for _ in range(3):  # every car is truncated at its 3rd step
        env.step(np.full(n, KEEP))
    before, steps = env.state.clone(), env.steps.clone()
    mask = np.array([True, False, False, True, False, False])
    obs, info = env.reset(options={"reset_mask": mask})
    kept = torch.from_numpy(~mask)
    assert torch.equal(env.state[kept], before[kept]) and torch.equal(env.steps[kept], steps[kept])
    assert not torch.equal(env.state[~kept], before[~kept]) and (env.steps[~kept] == 0).all()
    assert np.array_equal(info["_tile"], mask) and (info["tile"][~mask] == 0).all()
    assert np.array_equal(obs[~mask], env.observer(before[kept], env.tile[kept]).numpy())
    # next_step: the kept cars' pending autoreset stays (reward 0 on their next step), the reset cars move on
    reward = env.step(np.full(n, KEEP))[1]
    assert np.array_equal(reward, np.where(mask | (mode == "same_step"), -1.0, 0.0))
    for bad, text in ((mask.astype(int), "numpy bool array of shape"), (mask[:3], r"shape \(6,\)"),
                      (np.zeros(n, bool), "resets no car"), (mask.tolist(), "got list")):
        with pytest.raises(EnvError, match=rf"options\['reset_mask'\].*{text}"):
            env.reset(options={"reset_mask": bad})


def test_unseeded_vector_envs_draw_fresh_starts_and_seeded_ones_repeat():
    def starts(seed):
        env = RacecarVectorEnv(8, track="SSLSSRSS", observation="global", start="uniform")
        first, _ = env.reset(seed=seed)
        again, _ = env.reset()  # carries on from the seeded draws
        return first, again

    unseeded = [starts(None)[0] for _ in range(2)]
    assert not np.array_equal(*unseeded)
    a, b = starts(7), starts(7)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]) and not np.array_equal(a[0], a[1])


def test_rewards_are_float64_in_both_autoreset_modes():
    for mode in ("next_step", "same_step"):
        env = RacecarVectorEnv(2, track="S", max_episode_steps=2, autoreset_mode=mode)
        env.reset(seed=0)
        rewards = [env.step(np.full(2, KEEP))[1] for _ in range(3)]  # the 3rd: next_step's reset step (reward 0)
        assert all(r.dtype == np.float64 for r in rewards), mode
    assert rewards[-1].tolist() == [-1.0, -1.0]


# ---- Stable-Baselines3 ----

def test_sb3_vec_env_trains_ppo_and_works_under_vec_normalize():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecEnv, VecNormalize

    from ta_torch.envs import sb3_vec_env

    venv = sb3_vec_env("SS", 4, observation="local", start="uniform", max_episode_steps=50)
    assert isinstance(venv, VecEnv) and venv.num_envs == 4 and venv.venv.track.tiles == "SS"
    env = VecNormalize(venv)
    model = PPO("MlpPolicy", env, n_steps=32, batch_size=64, n_epochs=1, policy_kwargs={"net_arch": [16]}, seed=0,
                device="cpu")
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(256)
    assert model.num_timesteps == 256 and len(venv.episode_lengths) > 0
    assert any(not torch.equal(a, b) for a, b in zip(before, model.policy.parameters()))
    assert env.obs_rms.count > 256 and np.abs(env.normalize_obs(venv.reset())).max() <= env.clip_obs
    with pytest.raises(EnvError, match="unknown track name 'mX'"):
        sb3_vec_env("mX", 2)
