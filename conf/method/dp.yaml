# @package _global_
# dp: HRL with the DP abstract learner on the stored option model (abstract=dp, precompute=true); no flat stage.
defaults:
  - override /abstract: dp

stages:
  flat: false
  hrl: true
