# @package _global_
# One method of the peers comparison (conf/experiment/peers.yaml): flat value iteration and the HRL stage
# (value-iteration option library, DP abstract learner), as in the paper tables.
defaults:
  - override /low_level: value_iteration
stages:
  flat: true
  hrl: true
  peer: false
