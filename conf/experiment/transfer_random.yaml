# @package _global_
# Transfer benchmark: the default library (value iteration, 5x5x4) and abstract learners on 20 random tracks
# (conf/track/random.yaml: 5 lengths x 4 track seeds, each a lap or a course as its seed draws), never seen in tuning.
# Reproducible: track.seed fixes each track. The tuning set (tune_random.yaml) draws other track seeds: choose settings
# there, never here or on m1-m4.
#   ta-torch +experiment=transfer_random                    (80 jobs: method=flat,dp,dp_simulated,qlearning per track)
#   ta-torch +experiment=transfer_random method=flat,dp     (the DP only)
#   ta-torch +experiment=transfer_random seed=0,1,2,3,4     (learning seeds: per track mean over seeds, then summary)
# report_transfer_random.md: per track and learner the lap, regret, abstract CPU s and speed-ups; per learner the
# mean, 90th percentile and max of regret, abstract CPU s and speed-ups (also end to end) over all tracks and over the
# tracks of 40 tiles or more; transfer_random.png.
defaults:
  - /method: flat          # swept below
  - override /track: random
  - override /low_level: value_iteration
  - override /partition: paper
  - override /hydra/launcher: joblib_local

seed: 0
threads: 1

hydra:
  mode: MULTIRUN
  sweep:
    dir: outputs/multirun/transfer_random/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      track.n_tiles: 10,24,40,50,60   # even: each length allows a lap
      track.seed: 1,2,3,4             # the benchmark's track seeds; tune_random.yaml uses others
      method: flat,dp,dp_simulated,qlearning
  callbacks:
    library:
      _target_: ta_torch.callbacks.LibraryWarmup
    report:
      _target_: ta_torch.callbacks.SweepReport
      kind: transfer_random
