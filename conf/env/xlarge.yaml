# About 100x the paper's devices: M=30, N=270, K=50,000 at the paper's device density.
defaults:
  - env_schema
M: 30
N: 270
K: 50000
W: 25000.0
l_over_q: 4
