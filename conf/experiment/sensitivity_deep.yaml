# @package _global_
# Sensitivity, the deep RLDC arm: the best deep RLDC configuration of docs/deep.md
# trained at a quick budget (16 environments x 20 episodes x 100 slots = 32,000 env-slots per run)
# on the cells that matter: both demand regimes x the three systems (algo=rldc learns DC,
# algo=fixed_swarm keeps every follower in its swarm (DC = stay), algo=no_swarm under the default
# reading followers_only) x 3 training seeds = 18 runs; 10 greedy evaluation episodes on the
# common seeds. The paper's claims read: RLDC > fixed swarm > no swarm (learners on every side).
#   rldc-train -m experiment=sensitivity_deep
#   python scripts/sensitivity.py runs/sweeps/sensitivity runs/sweeps/sensitivity_swarm \
#       --deep runs/sweeps/sensitivity_deep --out docs/sensitivity.md --csv docs/figures/sensitivity.csv
# Budget: about 3 minutes per paper-scale run, 18 runs: about 30-40 minutes on 2 cores.
defaults:
  - override /learner: dqn
  - override /rewards: aligned
  - override /hydra/launcher: local

name: sensitivity_deep
threads: 1
progress: "off"

learner:
  explore:
    guide: 1.0
    epsilon_start: 0.3
  sigma: 0.5
  dueling: true
  checkpoint_replay: false

train:
  episodes: 20
  slots: 100
  batch_envs: 16
  checkpoint_every: 0

eval:
  episodes: 10
  every: 10

hydra:
  callbacks:
    sweep_timer:
      _target_: rldc.run.callbacks.SweepTimer
  job:
    env_set:
      OMP_NUM_THREADS: "1"
      MKL_NUM_THREADS: "1"
      OPENBLAS_NUM_THREADS: "1"
  sweeper:
    params:
      env: paper,capacity_bound
      algo: rldc,fixed_swarm,no_swarm
      seed: 0,1,2
