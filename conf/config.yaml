# rldc-train: tabular RLDC on the paper scenario (Table I) by default.
defaults:
  - config_schema
  - env: paper
  - algo: rldc
  - learner: tabular
  - rewards: paper
  - _self_
  - optional experiment: null  # after _self_: a preset's budget and name win over these
  - override hydra/help: rldc  # rldc-train --help (conf/hydra/help/rldc.yaml)

seed: 0
device: auto
threads: 1
name: default
tensorboard: true
progress: auto

env:
  T: ${train.slots}          # episode length comes from train.slots
  no_swarm: ${algo.no_swarm}  # the no_swarm baseline changes the system

train:
  episodes: 300
  slots: 100
  batch_envs: 1
  checkpoint_every: 50
  resume: null
  overwrite: false
  log_every: 1

eval:
  episodes: 5
  every: 50

hydra:
  job:
    chdir: false
    config:
      override_dirname:
        kv_sep: "-"   # run directory names hold no '=' or ',' (they paste into train.resume=)
        item_sep: "+"
        exclude_keys: [train.resume, train.overwrite, progress, name, hydra.launcher.n_jobs]
  run:
    dir: runs/${name}/${rldc_dirname:${hydra.job.override_dirname}}
  sweep:
    dir: runs/sweeps/${name}
    subdir: ${hydra.job.num}_${rldc_dirname:${hydra.job.override_dirname}}
