# @package _global_
# flat_qlearning: the flat baseline learned by batched Q-learning (low_level=qlearning), no HRL stage. Its flat
# learner tells it apart from method=flat (value iteration by default): an HRL job borrows the flat result of its own
# low-level learner (report.Baselines), so in the peers experiment the HRL job (value-iteration library) reads the
# value-iteration baseline, never this one.
defaults:
  - override /low_level: qlearning

stages:
  flat: true
  hrl: false
