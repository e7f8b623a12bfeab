# Myopic heuristic: densest neighbouring cells, popular placements, delegate when useful,
# return on low battery.
defaults:
  - algo_schema
name: greedy
er: threshold
ap: popularity
lt: greedy
dc: stay
ft: greedy
td: greedy
