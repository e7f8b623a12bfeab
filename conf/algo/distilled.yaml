# The distilled heads act on LT (set algo.ft=learn etc. for the decisions your heads.pt holds);
# every other decision follows the greedy heuristic's rules (greedy_rules: GUIDE_RULES).
# Use with learner=distilled.
defaults:
  - algo_schema
  - greedy_rules
  - _self_
name: distilled
lt: learn
