# @package _global_
# Fig. 3, tiny (tests, seconds): 3 velocities, 3 algorithms, 1 seed, 2 episodes of 10 slots.
defaults:
  - fig3
  - _self_

name: fig3_ci

train:
  episodes: 2
  slots: 10

eval:
  episodes: 2
  every: 2

hydra:
  sweeper:
    params:
      env.v: 10,20,50
      seed: 0
