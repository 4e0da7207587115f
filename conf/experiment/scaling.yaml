# @package _global_
# Scaling: how flat value iteration and the hierarchy grow with the track. Random laps and courses
# (conf/track/random.yaml) of 24, 50, 100, 200 and 400 tiles (24: a lap needs an even number of tiles), 3 track
# seeds each; method flat (value iteration on the whole track) and dp (the option library, learned once, its stored
# option model, the DP and the greedy lap). Every job records each stage's CPU time and peak memory (peak_rss_mib).
#   ta-torch +experiment=scaling                                   (60 jobs, the seeds in turn: seed 1's first)
#   ta-torch +experiment=scaling track.seed=1                      (20 jobs: one seed, every size)
#   ta-torch +experiment=scaling track.n_tiles=24,50,100           (the small sizes only)
# report_scaling.md: per size and kind (lap, course) the flat CPU s, the abstract, lap-controller and option-model CPU
# s, the peak memory of each stage, regret, speed-up and speed-up end to end; the least-squares slopes of log(CPU s)
# and log(peak MiB) against log(tiles); scaling.png (log-log, the slopes in the legend).
defaults:
  - /method: flat          # swept below
  - override /track: random
  - override /low_level: value_iteration
  - override /partition: paper
  - override /hydra/launcher: joblib_local

seed: 0
threads: 1
abstract:
  # An option that fails costs this many steps. It must exceed every completion cost of the lap: the default (1000)
  # is less than what is left of a lap of about 300 tiles or more, where failing would then look cheaper than
  # driving on (a 400-tile course stops on its first tile); a run refuses a failure cost below 5 steps a tile of
  # its track. Not part of the stored option model's settings.
  failure_cost: 10000.0

hydra:
  mode: MULTIRUN
  sweep:
    dir: outputs/multirun/scaling/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      track.seed: 1,2,3               # first, so that the jobs run seed by seed
      track.n_tiles: 24,50,100,200,400
      track.closed: true,false
      method: flat,dp
  callbacks:
    library:
      _target_: ta_torch.callbacks.LibraryWarmup
    report:
      _target_: ta_torch.callbacks.SweepReport
      kind: scaling
