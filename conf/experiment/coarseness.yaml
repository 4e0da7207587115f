# @package _global_
# Coarseness of the termination-set partition: 1x1x1, 3x3x2, 5x5x4 (the paper's) and 7x7x4 goal sets per region, and
# 5x5x4 and 7x7x4 as airports hierarchies (conf/partition/airports*.yaml), on one track (m4 unless track=... is
# given). Each partition learns its own option library; the report gives its learning time and its size on disk.
#   ta-torch +experiment=coarseness                          (m4; report_coarseness.md, coarseness.csv/.png)
#   ta-torch +experiment=coarseness track=m2
#   ta-torch +experiment=coarseness partition=single partition.n_u=1,3,5 partition.n_h=3 partition.n_v=1,4
#                                                           (any n_u, n_h, n_v; n_v is at most 4; a grid)
#   ta-torch +experiment=coarseness hydra/launcher=submitit_slurm hydra.launcher.timeout_min=1440   (SLURM)
# The flat stage is OFF by default: it does not depend on the partition, so running it in every job repeats the
# same (long) baseline. Regret then comes from a baseline: pass stages.flat=true to run it in every job, or point
# the report at a flat result of the same track:
#   ta-torch +experiment=coarseness hydra.callbacks.report.baseline=[outputs/multirun/paper_tables/<stamp>]
#   python -m ta_torch.report <sweep dir> --kind coarseness --baseline outputs/multirun/paper_tables/<stamp>
defaults:
  - override /track: m4
  - override /low_level: value_iteration
  - override /abstract: dp
  - override /hydra/launcher: joblib_local   # joblib, 2 jobs at once (conf/hydra/launcher/joblib_local.yaml)

seed: 0
threads: 1               # one torch thread per job; n_jobs jobs at once (keep threads * n_jobs <= cores)
stages:
  flat: false
  hrl: true

hydra:
  mode: MULTIRUN
  sweep:
    dir: outputs/multirun/coarseness/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      # conf/partition/*.yaml: 1, 18, 100 and 196 goal sets, and 100 and 196 as airports hierarchies
      partition: single,c3,paper,c7,airports,airports_c7
  callbacks:
    report:
      _target_: ta_torch.callbacks.SweepReport
      kind: coarseness
      baseline: []
