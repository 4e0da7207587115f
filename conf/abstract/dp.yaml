_target_: ta_torch.abstract.AbstractDP
samples_per_cell: 2      # entry states kept per (tile, goal cell) for the estimated model
option_step_limit: 100   # an option still running after this many steps fails
failure_cost: 1000.0
seed: ${seed}
