# @package _global_
# Ablations, quick (within 10 minutes on 2 cores; measured 2.5 min): 8 variants, 2 seeds, fewer episodes: 16 runs.
#   rldc-train -m experiment=ablation_quick
defaults:
  - ablation
  - _self_

name: ablation_quick

train:
  episodes: 150

eval:
  every: 75

hydra:
  sweeper:
    params:
      seed: 0,1
