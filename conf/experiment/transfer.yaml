# @package _global_
# Transfer: one option library (5x5x4 goal sets), learned once before the jobs start, reused on m1-m4 and on
# tracks it was never tuned for; each job learns only its abstract MDP, or the flat baseline (method: flat, dp,
# dp_simulated, qlearning; see paper_tables.yaml).
#   ta-torch +experiment=transfer
#   ta-torch +experiment=transfer track.tiles=SSLSSRSS,SLSRSLSR     (your own tile strings)
#   ta-torch +experiment=transfer seed=0,1,2,3,4                    (mean, sd, min-max over seeds)
#   ta-torch +experiment=transfer hydra/launcher=submitit_slurm '~hydra.callbacks.library'   (SLURM, see paper_tables)
#   ta-torch +experiment=transfer method=dp                         (HRL only; baseline times from another sweep:
#       python -m ta_torch.report <sweep dir> --kind transfer --baseline outputs/multirun/paper_tables/<stamp>)
# report_transfer.md, transfer.csv, learners.csv, jobs.csv: per track and learner the abstract and option model CPU
# s, HRL lap, flat CPU s and lap, speed-up and speed-up end to end, regret, library loaded.
defaults:
  - /method: flat          # swept below
  - override /low_level: value_iteration
  - override /partition: paper
  - override /hydra/launcher: joblib_local   # joblib, 2 jobs at once (conf/hydra/launcher/joblib_local.yaml)

seed: 0
threads: 1               # one torch thread per job; n_jobs jobs at once (keep threads * n_jobs <= cores)
library:
  reuse: true

hydra:
  mode: MULTIRUN
  sweep:
    dir: outputs/multirun/transfer/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      # m1, m2, m3, m4, then three tracks of their own (two courses and a closed lap)
      track.tiles: >-
        SSSLSSSS,SSSLSSRSSSSRSSLSSS,SSSSSLSLSRSLSLSSSSSL,SSSSSSSSSSSSSLSSSSSSLSSSSSRSSSSSLSSSSSLSSSSSSSSSSSSSSL,SSRSSRSSSLSS,SLSRSLSR,SSLSSLSSSSLSSLSS
      method: flat,dp,dp_simulated,qlearning
  callbacks:
    library:
      _target_: ta_torch.callbacks.LibraryWarmup
    report:
      _target_: ta_torch.callbacks.SweepReport
      kind: transfer
