# @package _global_
# The paper's tables over 5 seeds: paper_tables (m1-m4; flat, dp, dp_simulated, qlearning) for seed=0,1,2,3,4
# (80 jobs). Each stochastic stage takes the top-level seed (the DP's sample choice, Algorithm 1, Q-learning); value
# iteration has none, so its option library is learned once for every seed (the warm-up learns it) and its flat
# baseline gives the same lap for every seed (its CPU time still varies).
#   ta-torch +experiment=seeds
#   ta-torch +experiment=seeds track=m1 method=flat,dp seed=0,1      (smaller)
# report_tables.md: per track and learner the mean, sd and min-max over seeds of the lap, regret, speed-up and CPU
# times (and the speed-up end to end, the lap controller counted), and how many seeds finished; learners.png with
# error bars (one sd).
defaults:
  - paper_tables
  - _self_

hydra:
  sweep:
    dir: outputs/multirun/seeds/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      seed: 0,1,2,3,4
