_target_: ta_torch.abstract.AbstractDP
samples_per_cell: 4      # entry states kept per (tile, goal cell) for the estimated model (README: 1-4 compared)
option_step_limit: 100   # an option still running after this many steps fails
stuck_slack: 10          # ... and so does one running this many steps longer than its true cost predicts
prune_margin: null       # steps: skip options this much slower than the fastest from a sample (null: none)
snap_cells: 1            # model samples on every n-th grid node (coarser: more reuse, less accuracy)
failure_cost: 1000.0
seed: ${seed}
threads: 1               # the stage's batches are small: more threads mostly spin
precompute: true         # outcome tables of every tile context, built once per library and saved beside it
values: cell             # cell: the paper's completion C(k, c, g) per goal cell; entry: values at every entry node
