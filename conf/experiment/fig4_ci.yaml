# @package _global_
# Fig. 4, tiny (tests, seconds): S_L in {1, 10}, q in {25, 50, 75}, 1 seed, 2 episodes of 10 slots.
defaults:
  - fig4
  - _self_

name: fig4_ci

train:
  episodes: 2
  slots: 10

eval:
  episodes: 2
  every: 2

hydra:
  sweeper:
    params:
      env.S_L: 1,10
      seed: 0
