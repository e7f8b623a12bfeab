# @package _global_
# Sensitivity, quick (about a minute on 2 cores): the full factorial with 1 seed and 5
# evaluation episodes of 50 slots: 3 x 2 x 2 x 2 x 3 = 72 runs.
defaults:
  - sensitivity
  - _self_

name: sensitivity_quick

train:
  slots: 50

eval:
  episodes: 5

hydra:
  sweeper:
    params:
      seed: 0
