# A tiny scenario for tests and smoke runs: 2 swarms of 2 followers, 60 devices.
defaults:
  - env_schema
M: 2
N: 4
K: 60
W: 900.0
