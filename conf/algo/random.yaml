# Uniformly random valid actions for every decision.
defaults:
  - algo_schema
name: random
er: random
ap: random
lt: random
dc: random
ft: random
td: random
