# @package _global_
# One method of the peers comparison: Stable-Baselines3 DQN through ta_torch/Racecar-v0 (conf/peer/dqn.yaml).
defaults:
  - override /peer: dqn
stages:
  flat: false
  hrl: false
  peer: true
