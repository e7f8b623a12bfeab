# Expert iteration (rldc/learners/expert.py, docs/expert.md): rounds of collect (the current
# policy plays, the rollout planner labels sampled slots), fit (one advantage head per learned
# decision) and evaluate (the margin chosen on validation episodes, then the test episodes).
defaults:
  - expert_schema
