# The paper's learners: sparse Q tables, zero-initialised, epsilon-greedy, update rule (25).
defaults:
  - tabular_schema
beta: 0.1
sigma: 0.9
explore:
  epsilon: 0.1
q_over: independent
