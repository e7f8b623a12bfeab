# Fixed swarm baseline: RLDC without the DC learner; followers keep the initial round-robin swarms.
defaults:
  - algo_schema
name: fixed_swarm
dc: stay
