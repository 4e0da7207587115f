# @package _global_
# Tuning set: 10 random tracks (5 lengths x 2 track seeds), drawn with other track seeds and other lengths than the
# transfer benchmark's (transfer_random.yaml: track.seed=1,2,3,4, track.n_tiles=10,24,40,50,60), so that no tuning
# track can be a benchmark track (short laps are few: equal lengths and other seeds drew one 10-tile lap twice).
# Choose settings (abstract learners, pseudo-reward, budgets) on these, never on the benchmark or on m1-m4; then run
# the benchmark once.
#   ta-torch +experiment=tune_random
#   ta-torch +experiment=tune_random method=flat,dp abstract.samples_per_cell=2,4    (a setting swept over the set)
# The report is the benchmark's (kind transfer_random).
defaults:
  - transfer_random
  - _self_

hydra:
  sweep:
    dir: outputs/multirun/tune_random/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      track.n_tiles: 12,26,42,52,58   # even (laps possible); none of the benchmark's lengths
      track.seed: 101,102             # tuning only: never 1-4
