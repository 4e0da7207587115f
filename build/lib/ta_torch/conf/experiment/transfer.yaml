# @package _global_
# Transfer: one option library (5x5x4 goal sets), learned once before the jobs start, reused on m1-m4 and on
# tracks it was never tuned for; each job learns only its abstract MDP (and, for comparison, the flat baseline).
#   ta-torch +experiment=transfer
#   ta-torch +experiment=transfer track.tiles=SSLSSRSS,SLSRSLSR     (your own tile strings)
#   ta-torch +experiment=transfer hydra/launcher=submitit_slurm '~hydra.callbacks.library'   (SLURM, see paper_tables)
#   ta-torch +experiment=transfer stages.flat=false                 (HRL only; baseline times from another sweep:
#       python -m ta_torch.report <sweep dir> --kind transfer --baseline outputs/multirun/paper_tables/<stamp>)
# report_transfer.md and transfer.csv: per track abstract CPU s, HRL lap, flat CPU s and lap, library loaded.
defaults:
  - override /low_level: value_iteration
  - override /partition: paper
  - override /abstract: dp
  - override /hydra/launcher: joblib_local   # joblib, 2 jobs at once (conf/hydra/launcher/joblib_local.yaml)

seed: 0
threads: 1               # one torch thread per job; n_jobs jobs at once (keep threads * n_jobs <= cores)
stages:
  flat: true
  hrl: true
library:
  reuse: true

hydra:
  mode: MULTIRUN
  job:
    config:
      override_dirname:  # job folders named by what varies, without paths (a '/' would nest folders)
        exclude_keys: [experiment, library.dir, library.path, hydra.sweep.dir]
  sweep:
    dir: outputs/multirun/transfer/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      # m1, m2, m3, m4, then three tracks of their own (two courses and a closed lap)
      track.tiles: >-
        SSSLSSSS,SSSLSSRSSSSRSSLSSS,SSSSSLSLSRSLSLSSSSSL,SSSSSSSSSSSSSLSSSSSSLSSSSSRSSSSSLSSSSSLSSSSSSSSSSSSSSL,SSRSSRSSSLSS,SLSRSLSR,SSLSSLSSSSLSSLSS
  callbacks:
    library:
      _target_: ta_torch.callbacks.LibraryWarmup
    report:
      _target_: ta_torch.callbacks.SweepReport
      kind: transfer
