# Distilled RLDC: heads of a learned advantage over greedy, fitted offline by
# scripts/rollout_distil.py (docs/comparison.md), played here; they do not learn in the app.
# learner.heads: the heads.pt (or its run directory); learner.anchor: the acting margin (bit/J).
defaults:
  - distilled_schema
heads: ""  # required
