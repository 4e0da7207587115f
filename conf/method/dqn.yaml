# @package _global_
# dqn: Stable-Baselines3 DQN through ta_torch/Racecar-v0 (the peer stage, conf/peer/dqn.yaml); no flat or HRL stage.
# Needs the optional extra: pip install -e ".[peers]".
defaults:
  - override /peer: dqn

stages:
  flat: false
  hrl: false
  peer: true
