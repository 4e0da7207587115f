# ta-torch: flat baseline and termination-approximation HRL on one track.
defaults:
  - track: m1
  - low_level: value_iteration
  - partition: paper
  - abstract: dp
  - peer: dqn            # the deep RL agent of the peer stage (conf/peer: dqn, ppo)
  - _self_

seed: 0
resume: true             # a run whose output folder holds a complete results.json for this config is not run again
threads: null            # torch intra-op threads; null keeps torch's default
stages:
  flat: true             # the flat baseline (learn + greedy lap)
  hrl: true              # option library + abstract MDP + greedy hierarchical lap
  peer: false            # a Stable-Baselines3 agent (peer=dqn|ppo) trained through ta_torch/Racecar-v0

grid:                    # value-grid spacing (SPEC section 4)
  dx: 0.05               # m
  dy: 0.05               # m
  dh_deg: 10.0           # degrees, periodic
  dv: 0.1                # m per step

pseudo_reward:
  mode: graded           # graded | constant
  base: 5.0              # cost added for ending in a wrong goal cell
  per_block: 5.0         # graded: extra cost per block of L1 distance to the goal cell

eval:
  max_steps: 2000        # a greedy lap not finished by then counts as failed

controller:              # how the HRL policy drives its lap (policy.HRLController; results.json: hrl.drive_cpu_s)
  lookahead: 2           # at each tile entry every option is run on the track this many tiles ahead (0: argmin V + C)
  expand: 8              # the best first options run a tile further
  slack: 10              # a simulated option is cut off this many steps after its true cost predicts
  centre_tie: 0.25       # steps: among options this close to the best, the one nearest the centre line and straight on
  cruise_tie: 1.0        # steps: the same tie on a straight with cruise_ahead straights after it, top speed first
  cruise_ahead: 2        # straights (or the finish) after a straight for cruise_tie to apply

library:
  dir: outputs/libraries   # where learned option libraries are kept and reused
  path: null             # an explicit library file (transfer); null: dir / name-from-hash
  reuse: true            # load a matching library instead of learning it again

checkpoint:              # long learning stages save their state periodically; the same command resumes them
  enabled: true
  dir: outputs/checkpoints   # one file per stage, named by a hash of what defines its result
  every_s: 60.0          # seconds between checkpoints

tensorboard: true
figures: true            # figures/regions.png (the regions) and figures/laps.png (the greedy laps), also in TensorBoard
progress:
  every_s: 10            # seconds between progress lines of long loops in the log; 0 switches them off

hydra:
  run:
    dir: outputs/runs/${now:%Y-%m-%d_%H-%M-%S}_${track.name}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra:job.num}_${hydra:job.override_dirname}
  job:
    chdir: false
    config:
      override_dirname:  # job folders named by what varies, without paths (a '/' would nest folders)
        exclude_keys: [experiment, library.dir, library.path, checkpoint.dir, hydra.sweep.dir]
  callbacks:
    report:              # every sweep (-m) writes its report into the sweep folder when it ends (the experiments set kind)
      _target_: ta_torch.callbacks.SweepReport
