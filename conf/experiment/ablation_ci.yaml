# @package _global_
# Ablations, tiny (tests, seconds): 8 variants, 1 seed, 2 episodes of 10 slots.
defaults:
  - ablation
  - _self_

name: ablation_ci

train:
  episodes: 2
  slots: 10

eval:
  episodes: 2
  every: 2

hydra:
  sweeper:
    params:
      seed: 0
