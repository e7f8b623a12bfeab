# @package _global_
# Sensitivity of the no-swarm baseline's readings (docs/experiments.md): a factorial
# over env.no_swarm_mode (D15) x demand regime (env=paper, env=capacity_bound) x fixed policy
# (algo=random, algo=greedy) x env.follower_motion x env.l_over_q, 3 seeds:
# 3 x 2 x 2 x 2 x 3 x 3 = 216 runs of fixed policies (no learning: 1 episode played, then 10
# greedy evaluation episodes on the common seeds). Every run is a no-swarm run
# (algo.no_swarm=true); follower_motion and l_over_q change nothing under followers_only and
# every_uav (no swarm: followers step one small cell, never switch), only under swarm_geometry.
# The swarm system reference (same factors but the mode, which it ignores):
#   rldc-train -m experiment=sensitivity algo.no_swarm=false env.no_swarm_mode=followers_only
#   rldc-train -m experiment=sensitivity
#   python scripts/decompose.py runs/sweeps/sensitivity/<run>      # where the energy goes
# Budget: fixed policies only (measure with the _quick preset; docs/experiments.md).
defaults:
  - override /hydra/launcher: local

name: sensitivity
threads: 1
progress: "off"

algo:
  no_swarm: true  # the readings of env.no_swarm_mode apply only without swarms

train:
  episodes: 1  # fixed policies: nothing to learn
  slots: 100
  checkpoint_every: 0

eval:
  episodes: 10
  every: 1

hydra:
  callbacks:
    sweep_timer:
      _target_: rldc.run.callbacks.SweepTimer
  job:
    env_set:
      OMP_NUM_THREADS: "1"
      MKL_NUM_THREADS: "1"
      OPENBLAS_NUM_THREADS: "1"
  sweeper:
    params:
      env: paper,capacity_bound
      env.no_swarm_mode: followers_only,every_uav,swarm_geometry
      algo: random,greedy
      env.follower_motion: physical,literal
      env.l_over_q: 2,3,4
      seed: 0,1,2
