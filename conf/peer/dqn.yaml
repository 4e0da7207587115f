# Stable-Baselines3 DQN through ta_torch/Racecar-v0 (the peer stage: ta-torch stages.peer=true peer=dqn).
# Hyper-parameters: rl-baselines3-zoo, hyperparams/dqn.yml, MountainCar-v0 ("Tuned"; commit 019107e), the closest
# published task: discrete actions, -1 a step until a goal is reached. One change: 4 cars at once (n_envs) with
# train_freq 4 (vector steps), which keeps the zoo's 8 gradient steps per 16 transitions.
_target_: ta_torch.peers.SB3Agent
_convert_: all
algo: dqn
source: "rl-baselines3-zoo hyperparams/dqn.yml, MountainCar-v0 (commit 019107e)"
n_envs: 4
normalize: false
observation: local            # the tile-local features (ta_torch/envs/observe.py)
start: uniform                # training episodes start anywhere on the track; the greedy lap from the SPEC start
train_max_episode_steps: 500  # training episodes are truncated (and bootstrapped) after this many steps
steps_per_tile: 1700          # budget: environment steps x tiles (exploration_fraction is a share of it) ...
cpu_s_per_tile: 4.5           # ... and process CPU seconds x tiles (m4: 243 s); training stops at the first
n_seeds: 5                    # seeds seed, seed + 1, ...: one training and one greedy lap each
seed: ${seed}
log_every: 10000
hyperparameters:
  learning_rate: 4.0e-3
  batch_size: 128
  buffer_size: 10000
  learning_starts: 1000
  gamma: 0.98
  target_update_interval: 5000
  train_freq: 4               # zoo: 16 with one car
  gradient_steps: 8
  exploration_fraction: 0.2
  exploration_final_eps: 0.07
  policy_kwargs:
    net_arch: [256, 256]
