# @package _global_
# One method of the peers comparison: Stable-Baselines3 PPO through ta_torch/Racecar-v0 (conf/peer/ppo.yaml).
defaults:
  - override /peer: ppo
stages:
  flat: false
  hrl: false
  peer: true
