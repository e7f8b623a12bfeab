# Model-based reference: the greedy heuristic's joint action improved every slot by Monte-Carlo
# rollouts on copies of the simulator (rldc.algos.rollout.RolloutPlanner; docs/comparison.md).
# Needs train.batch_envs=1; a slot costs 8 batched steps of (candidates x mc) environments.
defaults:
  - algo_schema
  - greedy_rules  # the greedy heuristic's rules (GUIDE_RULES)
  - _self_
name: rollout
plan:
  decisions: [lt, dc, ft, td]
  horizon: 8
  mc: 8
  popularity: known
  positions: exact
  seed: 7
