_target_: ta_torch.learners.QLearning
n_cars: 4096         # cars simulated at once
n_steps: 2000        # batched steps
alpha: 0.3
epsilon_start: 0.5
epsilon_end: 0.05
rollout_len: 60      # steps before a car restarts at a new uniform state
seed: ${seed}
