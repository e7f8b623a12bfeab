# @package _global_
# Fig. 2 of the paper: energy efficiency vs the number of IoT devices K, for RLDC and the two
# baselines (fixed swarm, no swarm), 3 training seeds per point: 7 x 3 x 3 = 63 runs.
#   rldc-train -m experiment=fig2                  # joblib, 2 jobs at a time (conf/hydra/launcher/local.yaml)
#   rldc-train -m experiment=fig2 hydra/launcher=slurm hydra.launcher.partition=<p>
#   rldc-train -m experiment=fig2 learner=dqn      # the deep variant
#   python scripts/plot.py runs/sweeps/fig2
# K is listed heaviest first so the longest jobs start first (the figure sorts the axis).
# Budget: within 30 minutes on 2 cores (measured 17.8 min one job at a time; docs/results.md).
defaults:
  - override /hydra/launcher: local

name: fig2
threads: 1
progress: "off"

train:
  episodes: 150
  slots: 100  # T = 100 slots of 30 s per episode
  checkpoint_every: 0  # only the final checkpoint (scripts/deviation.py reads it)

eval:
  episodes: 5  # greedy, on the evaluation seeds shared by every run
  every: 75  # plus the untrained policy at episode 0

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
      env.K: 1900,1600,1300,1000,700,400,100
      algo: rldc,fixed_swarm,no_swarm
      seed: 0,1,2
