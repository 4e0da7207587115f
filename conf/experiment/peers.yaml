# @package _global_
# Peers, side by side: Stable-Baselines3's DQN and PPO trained through ta_torch/Racecar-v0, beside flat Q-learning,
# flat value iteration and the HRL stage, on m1-m4 (20 jobs: track x method, conf/method/*.yaml):
#   flat            flat value iteration, the HRL job's baseline (its library is value iteration's too)
#   flat_qlearning  flat Q-learning (low_level=qlearning), no HRL
#   dp              the HRL stage: value-iteration option library (learned once by the warm-up), DP abstract learner;
#                   its regret and speed-up borrow the value-iteration flat job of the same track (report.Baselines)
#   dqn, ppo        the deep agents (conf/peer/dqn.yaml, ppo.yaml)
#   ta-torch +experiment=peers                                   (needs pip install -e ".[peers]")
#   ta-torch +experiment=peers track=m1,m2 peer.n_seeds=1          (fewer tracks, one seed; any override works)
#   ta-torch +experiment=peers method=dqn,ppo                      (the deep agents only)
# The deep agents' budgets are in conf/peer/dqn.yaml and ppo.yaml (environment steps and CPU seconds per tile, 5
# seeds each); the flat baselines and the HRL stage run as in the tables. The warm-up learns the option library
# before the jobs start; report_peers.md and peers.csv are written into the sweep directory at the end.
defaults:
  - /method: flat          # swept below; an experiment using methods must not override /abstract itself
  - override /track: m1
  - override /partition: paper
  - override /hydra/launcher: joblib_local   # joblib, 2 jobs at once (conf/hydra/launcher/joblib_local.yaml)

seed: 0
threads: 1               # one torch thread per job; n_jobs jobs at once (keep threads * n_jobs <= cores)

hydra:
  mode: MULTIRUN
  sweep:
    dir: outputs/multirun/peers/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      track: m1,m2,m3,m4
      method: flat,flat_qlearning,dp,dqn,ppo
  callbacks:
    library:             # learn the shared library once, before the jobs start
      _target_: ta_torch.callbacks.LibraryWarmup
    report:
      _target_: ta_torch.callbacks.SweepReport
      kind: peers
