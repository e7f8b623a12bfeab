# The presets' default launcher: joblib (loky processes) on this machine, 2 jobs at a time.
# Laptop / workstation: raise n_jobs to the number of free cores (hydra.launcher.n_jobs=8).
# Each job trains with one torch thread (threads=1 in the presets) and one BLAS thread.
defaults:
  - joblib

n_jobs: 2
backend: loky
prefer: processes
verbose: 0
