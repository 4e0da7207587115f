# @package _global_
# The paper's Tables 1-2: flat baseline and HRL (5x5x4 = 100 goal sets) on m1-m4, one option library for all.
#   ta-torch +experiment=paper_tables                       (a multirun: hydra.mode is MULTIRUN)
#   ta-torch +experiment=paper_tables track=m1,m2           (fewer tracks; any override works)
#   ta-torch +experiment=paper_tables hydra.launcher.n_jobs=1 threads=2     (one job at a time, 2 threads)
#   ta-torch +experiment=paper_tables hydra/launcher=submitit_slurm hydra.launcher.cpus_per_task=1 \
#       hydra.launcher.timeout_min=1440 '~hydra.callbacks.library'   (SLURM: one array task per track; without
#       the warm-up callback, which would learn the library on the submitting host, the first jobs learn it)
# The report (report_tables.md, table1_baseline.csv, table2_hrl.csv) is written into the sweep directory at the end.
defaults:
  - override /track: m1
  - override /low_level: value_iteration
  - override /partition: paper
  - override /abstract: dp
  - override /hydra/launcher: joblib_local   # joblib, 2 jobs at once (conf/hydra/launcher/joblib_local.yaml)

seed: 0
threads: 1               # one torch thread per job; n_jobs jobs at once (keep threads * n_jobs <= cores)
stages:
  flat: true
  hrl: true

hydra:
  mode: MULTIRUN
  job:
    config:
      override_dirname:  # job folders named by what varies, without paths (a '/' would nest folders)
        exclude_keys: [experiment, library.dir, library.path, hydra.sweep.dir]
  sweep:
    dir: outputs/multirun/paper_tables/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      track: m1,m2,m3,m4
  callbacks:
    library:             # learn the shared library once, before the jobs start
      _target_: ta_torch.callbacks.LibraryWarmup
    report:
      _target_: ta_torch.callbacks.SweepReport
      kind: tables
