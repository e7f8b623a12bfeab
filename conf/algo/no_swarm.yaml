# No swarm baseline: every UAV serves its own small cell; no clustering, no delegation.
defaults:
  - algo_schema
name: no_swarm
no_swarm: true
dc: stay
td: never
