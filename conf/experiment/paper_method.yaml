# @package _global_
# The paper's own pipeline on m1-m4, measured the paper's way: Q-learning for the flat baseline and for the options
# (low_level=qlearning; the 5x5x4 library is learned once, before the jobs, by the warm-up, and every track reuses
# it), Algorithm 1 for the abstract MDP (abstract=qlearning: options run on the track). Speed-up = flat Q-learning
# CPU s / Algorithm 1's abstract-stage CPU s, as in the paper's Table 2.
#   ta-torch +experiment=paper_method                       (8 jobs: method=flat,qlearning per track)
#   ta-torch +experiment=paper_method seed=0,1,2,3,4        (Q-learning's library depends on its seed: the warm-up
#                                                           learns one per seed, each read by that seed's 4 tracks)
#   ta-torch +experiment=paper_method track=m1 low_level.n_cars=256 abstract.n_steps=200   (smaller budgets: every
#                                                           job, the flat one included, composes abstract=qlearning)
# report_paper_method.md: Tables 1-2, the learners' table, and each track against the paper's regret (13, 20, 18,
# 19%) and speed-up (10, 10, 12, 19x).
defaults:
  - /method: flat          # swept below: flat (Q-learning baseline) and qlearning (Algorithm 1)
  - override /track: m1
  - override /low_level: qlearning
  - override /partition: paper
  - override /abstract: qlearning   # every job, so abstract.* overrides apply to all (the flat job ignores it)
  - override /hydra/launcher: joblib_local

seed: 0
threads: 1

hydra:
  mode: MULTIRUN
  sweep:
    dir: outputs/multirun/paper_method/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      track: m1,m2,m3,m4
      method: flat,qlearning
  callbacks:
    library:
      _target_: ta_torch.callbacks.LibraryWarmup
    report:
      _target_: ta_torch.callbacks.SweepReport
      kind: paper_method
