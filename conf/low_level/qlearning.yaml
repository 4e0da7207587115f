_target_: ta_torch.learners.settings.QLearning
# the flat baseline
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
starts: jitter       # jitter: near live nodes, curriculum as above | nodes: exploring starts in sweeps
sweeps: 6            # node starts: sweeps over every (node, action) pair
shuffle: 0.1         # node starts: a pair moves at most this share of a sweep from value iteration's order
bootstrap: actions   # TD targets from the landing's least interpolated action cost | nodes: interpolated node values
seed: ${seed}
options:             # the option library (both option sets): these replace the settings above
  n_cars: 4096
  starts: nodes      # exploring starts: each sweep starts a car at every (node, action) pair, exit first
  sweeps: 6
  rollout_len: 1     # one step per start: only transitions from nodes, the points value iteration backs up
  alpha: 1.0         # deterministic dynamics: a target is exact for its entry
  bootstrap: nodes   # value iteration's operator, so both learners share a fixed point
