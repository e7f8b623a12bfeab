# @package _global_
# Sensitivity, tiny (tests, seconds): every factor at two levels or fewer on the tiny scenario's
# sizes (M = 2, N = 4, K = 60, W = 900 m), 1 episode of 5 slots, 1 evaluation episode:
# 3 modes x 2 demand regimes x 2 policies x 1 motion x 1 l_over_q = 12 runs.
defaults:
  - sensitivity
  - _self_

name: sensitivity_ci

env:
  M: 2
  N: 4
  K: 60
  W: 900.0

train:
  slots: 5

eval:
  episodes: 1

hydra:
  sweeper:
    params:
      env.follower_motion: physical
      env.l_over_q: 3
      seed: 0
