# @package _global_
# One method of an experiment (conf/method/): what a job of the sweep runs. The experiments sweep
# method=flat,dp,dp_simulated,qlearning, so that the flat baseline runs once per track and seed, in a job of its own,
# and the HRL jobs borrow it (report.Baselines). Outside an experiment: ta-torch +method=dp_simulated track=m4
#
# flat: the flat baseline only (low_level learns the whole track).
stages:
  flat: true
  hrl: false
