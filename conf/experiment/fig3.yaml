# @package _global_
# Fig. 3 of the paper: energy efficiency vs the UAV velocity v (m/s), for RLDC and the two
# baselines, 3 training seeds per point: 7 x 3 x 3 = 63 runs.
#   rldc-train -m experiment=fig3                  # add learner=dqn for the deep variant
#   python scripts/plot.py runs/sweeps/fig3
# The budget is Fig. 2's (fig2.yaml); measured 19.5 min one job at a time (docs/results.md).
defaults:
  - fig2
  - _self_

name: fig3

hydra:
  sweeper:
    params:
      env.K: 500  # Table I (a single value is not a sweep; kept here to replace fig2's list)
      env.v: 10,15,20,25,30,40,50
      algo: rldc,fixed_swarm,no_swarm
      seed: 0,1,2
