# @package _global_
# One method of an experiment (conf/method/): what a job of the sweep runs. The experiments sweep
# method=flat,dp,dp_simulated,qlearning, so that the flat baseline runs once per track and seed, in a job of its own,
# and the HRL jobs borrow it (report.Baselines); the peers experiment sweeps method=flat,flat_qlearning,dp,dqn,ppo.
# Outside an experiment: ta-torch +method=dp_simulated track=m4
#   flat            the flat baseline only, with the configured low_level (value iteration by default)
#   flat_qlearning  the flat baseline learned by Q-learning (low_level=qlearning), no HRL
#   dp              HRL, DP abstract learner on the stored option model
#   dp_simulated    HRL, DP abstract learner simulating its options in every run
#   qlearning       HRL, Algorithm 1 (the abstract learner)
#   dqn, ppo        a Stable-Baselines3 agent (the peer stage), no flat or HRL stage
#
# flat: the flat baseline only (low_level learns the whole track).
stages:
  flat: true
  hrl: false
