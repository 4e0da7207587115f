# @package _global_
# dp_entry: HRL with the DP solved at every entry node of the stored option model (abstract.values=entry), and the
# lap as the plain argmin of those values: no option is run on the track beyond the one the car drives, no ties.
defaults:
  - override /abstract: dp

abstract:
  values: entry
controller:
  lookahead: 0
  centre_tie: 0.0
  cruise_tie: 0.0
stages:
  flat: false
  hrl: true
