# The presets' default launcher: joblib (loky processes) on this machine, as many jobs at a time
# as the usable cores (CPU affinity and cgroup quota) divided by each job's torch threads
# (`threads`, 1 by default), so the cores are busy and never oversubscribed. Set a number with
# hydra.launcher.n_jobs=4. (Hydra's own hydra/launcher=joblib takes n_jobs=-1: every core the
# machine reports, whatever `threads` is.)
defaults:
  - joblib

n_jobs: ${rldc_jobs:${threads}}
backend: loky
prefer: processes
verbose: 0
