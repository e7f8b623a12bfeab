# @package _global_
# Fig. 2, tiny (tests, seconds): 2 values of K, 3 algorithms, 2 seeds, 2 episodes of 10 slots.
defaults:
  - fig2
  - _self_

name: fig2_ci

train:
  episodes: 2
  slots: 10

eval:
  episodes: 2
  every: 2

hydra:
  sweeper:
    params:
      env.K: 400,100
      seed: 0,1
