# Distilled RLDC: heads of a learned advantage over greedy, fitted by a learner=expert run
# (docs/expert.md), played here; they do not learn in the app.
# learner.heads: the heads.pt (or its run directory); learner.explore.anchor: the acting margin (bit/J).
defaults:
  - distilled_schema
heads: ""  # required
