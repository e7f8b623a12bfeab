# @package _global_
# Fig. 2, quick (within 10 minutes on 2 cores; measured 3.4 min): 4 values of K, 2 seeds, fewer episodes: 24 runs.
#   rldc-train -m experiment=fig2_quick
defaults:
  - fig2
  - _self_

name: fig2_quick

train:
  episodes: 100

eval:
  every: 100

hydra:
  sweeper:
    params:
      env.K: 1900,1300,700,100
      seed: 0,1
