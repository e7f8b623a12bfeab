# @package _global_
# Fig. 4 of the paper: RLDC's energy efficiency vs the storage capacity S_L of each leader
# (1..10 applications of C = 10; AP then has C(10, S_L) placements, 1 to 252), for small grid
# sides q in {25, 50, 75} m (large grid l = 3q; the region stays 2500 m), 3 training seeds:
# 10 x 3 x 3 = 90 runs.
#   rldc-train -m experiment=fig4                  # add learner=dqn for the deep variant
#   python scripts/plot.py runs/sweeps/fig4
# Budget: within 30 minutes on 2 cores (measured 19.6 min one job at a time; docs/results.md).
defaults:
  - fig2
  - _self_

name: fig4

train:
  episodes: 100  # 90 runs of RLDC (the slowest algorithm): fewer episodes than Fig. 2/3

eval:
  every: 50

hydra:
  sweeper:
    params:
      env.K: 500  # Table I (replaces fig2's list)
      env.q: 25,50,75
      env.S_L: 1,2,3,4,5,6,7,8,9,10
      algo: rldc
      seed: 0,1,2
