# Algorithm 1 (ta_torch/abstract/qlearning.py): completion values learned by cars running options on the track.
_target_: ta_torch.abstract.AbstractQLearning
n_cars: 8192             # cars at once in the sweep (and the laps)
explore_cars: 512        # cars at once while exploring (chosen on the tuning tracks: tune_random)
explore_steps: 600       # explore: at most this many batched steps ...
explore_window: 2        # ... restarting cars at entries of the last tiles reached ...
min_entries: 24          # ... until every tile has this many recorded entry states
samples_per_cell: 4      # entry states recorded per (tile, goal cell)
sweep_options: 5         # sweep: options run from each entry, the best ranked (null: every one in time; tune_random)
sweep_lag: 0.5           # a tile's sweep starts when this share of the next tile's option runs is still running (tune_random)
prune_margin: null       # steps: the sweep skips options this much slower than the fastest from an entry
lap_steps: 0             # laps from the start after the sweep (epsilon from epsilon_start to epsilon_end)
alpha: 0.1               # floor of the step size: alpha_n = max(alpha, 1 / n)
epsilon_explore: 0.5     # exploration while exploring
epsilon_start: 0.2
epsilon_end: 0.0
start_share: 0.2         # explore restarts at the SPEC start state (the others at recorded entries)
option_step_limit: 100   # an option still running after this many steps fails ...
stuck_slack: 3           # ... and so does one running this many steps longer than its true cost predicts
lap_step_limit: 2000
failure_cost: 1000.0
seed: ${seed}
threads: 1               # the stage's batches are small: a second thread mostly spins (README)
