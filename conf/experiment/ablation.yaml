# @package _global_
# Ablations of RLDC: each learned decision replaced in turn by a fixed rule (rldc/algos/rules.py),
# plus the full RLDC, on the paper's scenario (Table I), 3 training seeds: 8 x 3 = 24 runs.
#   rldc-train -m experiment=ablation
#   python scripts/ablate.py --no-run runs/sweeps/ablation      # table and bar chart
# A sweep element is a whole algo node ({name, decision: rule}) assigned over the rldc group.
# Budget: within 30 minutes on 2 cores (measured 5.1 min; docs/experiments.md).
defaults:
  - fig2
  - _self_

name: ablation

train:
  episodes: 300

eval:
  every: 100

hydra:
  sweep:
    subdir: ${hydra.job.num}_${algo.name}+seed-${seed}  # no "=" or ",": it pastes into train.resume=
  sweeper:
    params:
      env.K: 500  # Table I (replaces fig2's list)
      algo: rldc
      ++algo: >-
        {name:rldc},
        {name:er_threshold,er:threshold},
        {name:ap_popularity,ap:popularity},
        {name:lt_random,lt:random},
        {name:dc_stay,dc:stay},
        {name:ft_random,ft:random},
        {name:td_always,td:always},
        {name:td_never,td:never}
      seed: 0,1,2
