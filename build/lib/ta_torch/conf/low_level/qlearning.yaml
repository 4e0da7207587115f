_target_: ta_torch.learners.QLearning
n_cars: 4096         # cars simulated at once
steps_per_tile: 150  # curriculum: batched steps per tile (a turn gets ~2.5x), the frontier moving from the last tile to tile 0
window: 2            # curriculum: cars start uniformly in the frontier tile and the next window - 1 tiles
refresh: 0.1         # curriculum: share of starts anywhere from the frontier to the finish
n_steps: 300         # final phase: batched steps with starts uniform over the whole track (or option tile)
start_share: 0.0     # final phase: share of starts at the start state
alpha: 0.3
epsilon_start: 0.5
epsilon_end: 0.05
rollout_len: 15      # steps before a car restarts at a new start state
seed: ${seed}
