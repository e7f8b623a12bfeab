# About 10x the paper: M=10, N=90, K=10,000 at the paper's device density and ratios
# (N/M = 9 followers per leader is too many for 3x3 cells, so l_over_q = 4 and N/M = 9 of 16).
defaults:
  - env_schema
M: 10
N: 90
K: 10000
W: 11200.0
l_over_q: 4
