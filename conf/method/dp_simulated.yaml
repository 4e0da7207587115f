# @package _global_
# dp_simulated: HRL with the DP abstract learner simulating its options from the states it reaches, in every run
# (abstract=dp, abstract.precompute=false): the abstract stage pays for the option runs the stored model moves out.
defaults:
  - override /abstract: dp

abstract:
  precompute: false
stages:
  flat: false
  hrl: true
