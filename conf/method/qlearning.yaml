# @package _global_
# qlearning: HRL with Algorithm 1 (abstract=qlearning): options run on the track while the completion values learn.
defaults:
  - override /abstract: qlearning

stages:
  flat: false
  hrl: true
