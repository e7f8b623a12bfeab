# @package _global_
# Fig. 4, quick (within 10 minutes on 2 cores; measured 2.3 min): S_L in {1, 4, 7, 10}, 2 seeds: 24 runs.
#   rldc-train -m experiment=fig4_quick
defaults:
  - fig4
  - _self_

name: fig4_quick

train:
  episodes: 100

eval:
  every: 100

hydra:
  sweeper:
    params:
      env.S_L: 1,4,7,10
      seed: 0,1
