# The distilled heads act on LT (set algo.ft=learn etc. for the decisions your heads.pt holds);
# every other decision follows the greedy heuristic's rules. Use with learner=distilled.
defaults:
  - algo_schema
name: distilled
er: threshold
ap: popularity
lt: learn
dc: stay
ft: greedy
td: greedy
