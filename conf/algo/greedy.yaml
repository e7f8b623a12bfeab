# Myopic heuristic: densest neighbouring cells, popular placements, delegate when useful,
# return on low battery. Its rules are defined once, as GUIDE_RULES (rldc/algos/coordinator.py),
# stored as the node greedy_rules.
defaults:
  - algo_schema
  - greedy_rules
  - _self_
name: greedy
