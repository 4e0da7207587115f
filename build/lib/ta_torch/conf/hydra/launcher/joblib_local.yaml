# The joblib launcher with 2 jobs at once (the experiments' default): hydra/launcher=joblib_local.
# More at once: hydra.launcher.n_jobs=4; on a SLURM cluster use hydra/launcher=submitit_slurm instead.
defaults:
  - joblib
  - _self_

n_jobs: 2
