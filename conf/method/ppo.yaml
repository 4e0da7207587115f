# @package _global_
# ppo: Stable-Baselines3 PPO through ta_torch/Racecar-v0 (the peer stage, conf/peer/ppo.yaml); no flat or HRL stage.
# Needs the optional extra: pip install -e ".[peers]".
defaults:
  - override /peer: ppo

stages:
  flat: false
  hrl: false
  peer: true
