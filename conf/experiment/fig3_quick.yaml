# @package _global_
# Fig. 3, quick (within 10 minutes on 2 cores; measured 4.7 min): 5 velocities, 2 seeds, fewer episodes: 30 runs.
#   rldc-train -m experiment=fig3_quick
defaults:
  - fig3
  - _self_

name: fig3_quick

train:
  episodes: 100

eval:
  every: 100

hydra:
  sweeper:
    params:
      env.v: 10,15,20,30,50
      seed: 0,1
