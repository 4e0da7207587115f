# @package _global_
# The paper's Tables 1-2: flat baseline and HRL (5x5x4 = 100 goal sets) on m1-m4, one option library for all, and the
# speed-up of each abstract learner beside the DP's (method: conf/method/*.yaml, one job each per track):
#   flat          the flat baseline (value iteration), once per track; the HRL jobs borrow it
#   dp            DP on the stored option model (the tables' headline learner)
#   dp_simulated  DP simulating its options in every run (abstract.precompute=false)
#   qlearning     Algorithm 1
#   ta-torch +experiment=paper_tables                       (a multirun: hydra.mode is MULTIRUN; 16 jobs)
#   ta-torch +experiment=paper_tables track=m1,m2           (fewer tracks; any override works)
#   ta-torch +experiment=paper_tables method=flat,dp        (the DP only: its tables then say the other learners were not run)
#   ta-torch +experiment=paper_tables seed=0,1,2,3,4        (seeds: the report gives mean, sd and min-max; see seeds.yaml)
#   ta-torch +experiment=paper_tables hydra.launcher.n_jobs=1 threads=2     (one job at a time, 2 threads)
#   ta-torch +experiment=paper_tables hydra/launcher=submitit_slurm hydra.launcher.cpus_per_task=1 \
#       hydra.launcher.timeout_min=1440 '~hydra.callbacks.library'   (SLURM: one array task per job; without
#       the warm-up callback, which would learn the library on the submitting host, the first jobs learn it)
# The report (report_tables.md, table1_baseline.csv, table2_hrl.csv, learners.csv, jobs.csv, learners.png) is
# written into the sweep directory at the end.
defaults:
  - /method: flat          # swept below; an experiment using methods must not override /abstract itself
  - override /track: m1
  - override /low_level: value_iteration
  - override /partition: paper
  - override /hydra/launcher: joblib_local   # joblib, 2 jobs at once (conf/hydra/launcher/joblib_local.yaml)

seed: 0
threads: 1               # one torch thread per job; n_jobs jobs at once (keep threads * n_jobs <= cores)

hydra:
  mode: MULTIRUN
  sweep:
    dir: outputs/multirun/paper_tables/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      track: m1,m2,m3,m4
      method: flat,dp,dp_simulated,qlearning
  callbacks:
    library:             # learn the shared library (and the DP's option model) once, before the jobs start
      _target_: ta_torch.callbacks.LibraryWarmup
    report:
      _target_: ta_torch.callbacks.SweepReport
      kind: tables
