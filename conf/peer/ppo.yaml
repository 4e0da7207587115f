# Stable-Baselines3 PPO through ta_torch/Racecar-v0 (the peer stage: ta-torch stages.peer=true peer=ppo).
# Hyper-parameters: rl-baselines3-zoo, hyperparams/ppo.yml, MountainCar-v0 (commit 00128b5): 16 cars, 16 steps per
# rollout, VecNormalize on observations and rewards; the rest SB3's defaults (lr 3e-4, batch 64, clip 0.2, 64x64).
_target_: ta_torch.peers.SB3Agent
_convert_: all
algo: ppo
source: "rl-baselines3-zoo hyperparams/ppo.yml, MountainCar-v0 (commit 00128b5)"
n_envs: 16
normalize: true
observation: local
start: uniform
train_max_episode_steps: 500
steps_per_tile: 22000
cpu_s_per_tile: 4.5
n_seeds: 5
seed: ${seed}
log_every: 50000
hyperparameters:
  n_steps: 16
  gae_lambda: 0.98
  gamma: 0.99
  n_epochs: 4
  ent_coef: 0.0
