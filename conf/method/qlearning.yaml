# @package _global_
# One method of the peers comparison: the flat baseline learned by batched Q-learning (no HRL stage).
defaults:
  - override /low_level: qlearning
stages:
  flat: true
  hrl: false
  peer: false
