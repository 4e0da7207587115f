"""Stable-Baselines3 through the racecar environments: a short DQN training, the SB3 adapter of the vector
environment, the peer stage under its budget, the peers experiment and its report."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import gymnasium as gym
import hydra
import numpy as np
import pytest
import torch
from reference_sim import replay_trajectory
from stable_baselines3 import DQN

import ta_torch.app
import ta_torch.memory
from ta_torch.app import plan
from ta_torch.envs import RACECAR_ID
from ta_torch.envs.sb3 import RacecarSB3VecEnv
from ta_torch.errors import ConfigError
from ta_torch.peers import SB3Agent, greedy_lap, run_peer
from ta_torch.report import write_report
from ta_torch.track import STANDARD_TRACKS, make_track


@pytest.fixture(autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_sb3_dqn_trains_through_the_environment_and_its_greedy_lap_replays():
    env = gym.make(RACECAR_ID, track="SSLS", start="uniform", max_episode_steps=200)
    model = DQN("MlpPolicy", env, learning_starts=500, train_freq=16, gradient_steps=2, batch_size=64,
                policy_kwargs={"net_arch": [64, 64]}, exploration_fraction=0.5, seed=0, device="cpu")
    before = [p.detach().clone() for p in model.q_net.parameters()]
    model.learn(2000)  # a few seconds: 2,000 steps of one car, 124 gradient steps
    assert model.num_timesteps == 2000 and model.replay_buffer.size() == 2000
    assert model._n_updates > 0 and any(not torch.equal(a, b) for a, b in zip(before, model.q_net.parameters()))
    lap = greedy_lap(model, make_track("SSLS"), "local", 200, "dqn")
    trajectory = lap.to_json()
    assert trajectory["policy"] == "dqn" and len(trajectory["states"]) == len(trajectory["actions"]) + 1
    assert replay_trajectory(trajectory) is None  # finished or not, every step is the SPEC's


def test_sb3_adapter_hands_over_terminal_observations_and_truncation():
    venv = RacecarSB3VecEnv(4, track="S", observation="global", max_episode_steps=6)
    venv.seed(0)
    first = venv.reset()
    even = np.arange(4) % 2 == 0
    for t in range(6):
        obs, reward, done, infos = venv.step(np.where(even, 5 if t < 4 else 4, 4))
        if t == 3:  # the even cars cross the finish line: terminal, not truncated, reset at once
            assert np.array_equal(done, even) and all(not infos[i]["TimeLimit.truncated"] for i in (0, 2))
            assert infos[0]["terminal_observation"][0] > 1.0 and np.array_equal(obs[even], first[even])
            assert infos[1] == {} and infos[0]["episode"] == {"r": -4.0, "l": 4}
    assert np.array_equal(done, ~even) and all(infos[i]["TimeLimit.truncated"] for i in (1, 3))
    assert venv.episodes_finished == 2 and venv.episode_lengths == [4, 4, 6, 6] and (reward == -1).all()


@pytest.mark.parametrize("algo", ["dqn", "ppo"])
def test_the_peer_stage_keeps_its_budget_and_saves_laps_that_replay(tmp_path, algo):
    hyper = {"dqn": {"learning_starts": 100, "train_freq": 4, "gradient_steps": 1, "batch_size": 32,
                     "policy_kwargs": {"net_arch": [32]}},
             "ppo": {"n_steps": 16, "batch_size": 64, "n_epochs": 1, "policy_kwargs": {"net_arch": [32]}}}[algo]
    agent = SB3Agent(algo, hyper, n_envs=4, normalize=algo == "ppo", steps_per_tile=300, cpu_s_per_tile=30.0,
                     n_seeds=2, seed=3, log_every=200)
    logged = []
    out = run_peer(agent, make_track("SS"), tmp_path, 200, lambda tag, v, s: logged.append(tag))
    assert [r["seed"] for r in out["runs"]] == [3, 4] and out["budget"] == {"env_steps": 600, "cpu_s": 60.0}
    for run in out["runs"]:
        assert run["stopped_by"] == "env_steps" and 600 <= run["env_steps"] < 600 + 256
        assert run["replay"] is None and run["cpu_s"] > 0
        for suffix, summary in (("", run), ("-predict", run["predict"])):
            lap = json.loads((tmp_path / "trajectories" / f"{algo}-seed{run['seed']}{suffix}.json").read_text())
            assert replay_trajectory(lap) is None and lap["finished"] == summary["finished"]
            assert summary["replay"] is None and lap["steps"] == summary["steps"]
    assert out["laps_finished"] == sum(r["finished"] for r in out["runs"])
    assert f"{algo}/seed3/episodes_finished" in logged
    tiny = SB3Agent(algo, hyper, n_envs=4, steps_per_tile=10**6, cpu_s_per_tile=0.3)
    run, = run_peer(tiny, make_track("SS"), tmp_path, 50)["runs"]
    assert run["stopped_by"] == "cpu_s" and 0.6 <= run["cpu_s"] < 5.0


def test_bad_peer_settings_name_the_key():
    with pytest.raises(ConfigError, match="peer.algo='a2c' is unknown; choose one of dqn, ppo"):
        SB3Agent("a2c")
    with pytest.raises(ConfigError, match="peer.start='anywhere' is unknown"):
        SB3Agent("dqn", start="anywhere")
    with pytest.raises(ConfigError, match="peer.cpu_s_per_tile must be > 0"):
        SB3Agent("ppo", cpu_s_per_tile=0)


# ---- the peers experiment ----

@pytest.fixture(scope="module")
def compose():
    with hydra.initialize_config_dir(config_dir=ta_torch.app.CONF_DIR, version_base="1.3"):
        yield lambda overrides: hydra.compose("config", overrides=overrides, return_hydra_config=True)


def test_peers_experiment_sweeps_five_methods_on_m1_to_m4(compose, monkeypatch):
    monkeypatch.setattr(ta_torch.memory, "available_bytes", lambda: 24 * 2**30)
    cfg = compose(["+experiment=peers"])
    assert cfg.hydra.sweeper.params.track == "m1,m2,m3,m4"
    assert cfg.hydra.sweeper.params.method == "flat,flat_qlearning,dp,dqn,ppo"
    assert cfg.hydra.callbacks.report.kind == "peers" and cfg.threads == 1
    # method: (flat learner, stages flat, hrl, peer); the HRL job's library is value iteration's, as is the flat
    # baseline it borrows (method=flat), never flat_qlearning's
    expected = {"flat": ("ValueIteration", True, False, False), "flat_qlearning": ("QLearning", True, False, False),
                "dp": ("ValueIteration", False, True, False), "dqn": (None, False, False, True),
                "ppo": (None, False, False, True)}
    for method, (learner, flat, hrl, peer) in expected.items():
        job = compose(["+experiment=peers", f"method={method}", "track=m4"])
        assert (job.stages.flat, job.stages.hrl, job.stages.peer) == (flat, hrl, peer)
        if learner:
            assert job.low_level._target_.endswith(f".{learner}")
        if hrl:
            assert job.abstract._target_.endswith("AbstractDP") and job.abstract.precompute
        p = plan(job)
        assert (p.peer is not None) == peer and (p.library_path is not None) == hrl
        if peer:
            assert p.peer.algo == method and p.peer.observation == "local" and p.peer.n_seeds == 5
            assert p.peer.budget(p.track)["cpu_s"] == pytest.approx(4.5 * 54)  # m4: more than flat Q-learning
    flat_vi, flat_q, hrl = (compose(["+experiment=peers", f"method={m}", "track=m4"]) for m in
                            ("flat", "flat_qlearning", "dp"))
    assert hrl.low_level == flat_vi.low_level != flat_q.low_level  # what report.Baselines matches on


def _peer_job(folder: Path, name: str, tiles: str, config=None, **stages) -> None:
    (folder / name).mkdir(parents=True)
    (folder / name / "results.json").write_text(json.dumps({"track": tiles, **stages, "config": config or {}}))


def _csv(path: Path) -> list[dict]:
    with path.open() as f:
        return list(csv.DictReader(f))


VI = {"seed": 0, "low_level": {"_target_": "ta_torch.learners.settings.ValueIteration", "max_sweeps": 500}}
QL = {"seed": 0, "low_level": {"_target_": "ta_torch.learners.settings.QLearning", "seed": 0}}


def test_peers_report_writes_one_table_of_every_method(tmp_path):
    m1 = STANDARD_TRACKS["m1"]
    # flat Q-learning comes first in the sweep: the HRL job must still borrow the value-iteration baseline
    _peer_job(tmp_path, "0_method=flat_qlearning,track=m1", m1, QL,
              flat={"steps": None, "finished": False, "cpu_s": 23.7, "wall_s": 25.0, "updates": 7_000_000,
                    "learner": {"name": "qlearning"}})
    _peer_job(tmp_path, "1_method=flat,track=m1", m1, VI,
              flat={"steps": 24, "finished": True, "cpu_s": 7.7, "wall_s": 8.0, "nodes": 1000,
                    "learner": {"name": "value_iteration"}})
    _peer_job(tmp_path, "2_method=dp,track=m1", m1, VI,
              hrl={"steps": 25, "finished": True, "cpu_s": 0.33, "wall_s": 0.4, "partition": "5x5x4",
                   "abstract": {"name": "dp", "precompute": True},
                   "library": {"cpu_s": 248.0, "loaded": True}, "option_model": {"cpu_s": 20.0},
                   "drive_cpu_s": 0.44})
    runs = [{"seed": s, "steps": steps, "finished": steps is not None, "cpu_s": 36.0, "env_steps": 12000,
             "predict": {"steps": 40 if s == 0 else None, "finished": s == 0}}
            for s, steps in enumerate([30, 34, None, 32, 30])]
    _peer_job(tmp_path, "3_method=dqn,track=m1", m1, {"seed": 0},
              peer={"agent": "dqn", "runs": runs, "steps": None, "finished": False, "cpu_s": 36.0, "wall_s": 40.0,
                    "budget": {"env_steps": 12000, "cpu_s": 36.0}, "config": {"source": "zoo dqn.yml"}})
    md = write_report(tmp_path).read_text()  # auto: a peer stage -> peers
    assert "# peers report" in md and "Hyper-parameters: dqn: zoo dqn.yml." in md
    assert "| m1 | value iteration (flat) | 24 | 1/1 | 9,000 | 7.7 | - | - | - | - | - | - | - |" in md
    # regret (25 - 24) / 25, speed-up 7.7 / 0.33 and end to end 7.7 / (0.33 + 0.44) against value iteration's lap
    # (Q-learning's did not finish)
    assert "| m1 | HRL | 25 | 1/1 | - | 0.330 | 248 | 20.0 | 4% | 23.3x | 10.0x | - | - |" in md
    assert "| m1 | Q-learning (flat) | not finished | 0/1 | 7,000,000 | 23.7 | - | - | - | - | - | - | - |" in md
    assert ("| m1 | dqn | 31.5 ± 1.9 (30-34) | 4/5 | 12,000 | 36.0 | - | - | - | - | - | 12,000 steps, 36 s "
            "| 1/5: 40 |" in md)
    rows = _csv(tmp_path / "peers.csv")
    assert [r["method"] for r in rows] == ["value iteration (flat)", "HRL", "Q-learning (flat)", "dqn"]
    assert rows[2]["lap steps"] == "not finished" and rows[3]["laps finished"] == "4/5"
    assert rows[3]["lap steps"] == "31.5" and rows[3]["lap steps min"] == "30" and rows[3]["lap steps max"] == "34"
    assert float(rows[1]["speed-up"]) == pytest.approx(7.7 / 0.33, abs=1e-3)
    assert float(rows[1]["speed-up end to end"]) == pytest.approx(7.7 / (0.33 + 0.44), abs=1e-3)
    jobs = {j["job"]: j for j in _csv(tmp_path / "jobs.csv")}
    assert jobs["2_method=dp,track=m1"]["flat from"] == "1_method=flat,track=m1"
    assert jobs["3_method=dqn,track=m1"]["method"] == "dqn" and jobs["3_method=dqn,track=m1"]["flat from"] == ""
    assert [jobs[f"{k}"]["flat learner"] for k in ("0_method=flat_qlearning,track=m1", "1_method=flat,track=m1")] == [
        "Q-learning", "value iteration"]


def test_peers_report_reads_a_job_with_both_flat_and_hrl_stages(tmp_path):
    """A job that ran flat value iteration and the HRL stage together (the peers sweep before methods) gives both
    rows, and its regret is its own."""
    m2 = STANDARD_TRACKS["m2"]
    config = {**VI, "abstract": {"_target_": "ta_torch.abstract.AbstractDP", "precompute": True}}
    _peer_job(tmp_path, "0_method=value_iteration,track=m2", m2, config, regret=0.1, speedup=12.0,
              flat={"steps": 90, "finished": True, "cpu_s": 60.0, "nodes": 2000, "learner": {"name": "value_iteration"}},
              hrl={"steps": 100, "finished": True, "cpu_s": 5.0, "partition": "5x5x4", "library": {"cpu_s": 248.0}})
    write_report(tmp_path, "peers")
    rows = _csv(tmp_path / "peers.csv")
    assert [(r["track"], r["method"], float(r["lap steps"])) for r in rows] == [
        ("m2", "value iteration (flat)", 90), ("m2", "HRL", 100)]
    assert float(rows[0]["env steps"]) == 18000 and float(rows[1]["regret"]) == 0.1
    assert float(rows[1]["speed-up"]) == 12.0 and float(rows[1]["library CPU s"]) == 248.0


@pytest.mark.slow
def test_peers_sweep_runs_through_hydra_and_reports_itself(tmp_path):
    from test_experiments import TINY, _sweep

    sweep = tmp_path / "sweep"
    _sweep(["+experiment=peers", "track=m1", "track.tiles=SS", "method=flat,dp,dqn", *TINY, "peer.n_seeds=2",
            "peer.steps_per_tile=300", "peer.hyperparameters.learning_starts=100", f"library.dir={tmp_path / 'lib'}",
            f"hydra.sweep.dir={sweep}"], cwd=tmp_path)
    rows = _csv(sweep / "peers.csv")
    assert [r["method"] for r in rows] == ["value iteration (flat)", "HRL", "dqn"]
    assert (sweep / "report_peers.md").exists() and float(rows[1]["speed-up"]) > 0  # borrowed from method=flat
    hrl_job, = (j for j in _csv(sweep / "jobs.csv") if j["method"] == "dp")
    assert "method=flat" in hrl_job["flat from"]
    dqn_dir = next(p for p in sweep.iterdir() if "method=dqn" in p.name)
    for seed in (0, 1):
        assert replay_trajectory(json.loads((dqn_dir / "trajectories" / f"dqn-seed{seed}.json").read_text())) is None
