# The paper's scenario: Table I with model-spec.md's readings (all keys: rldc/scenario.py).
defaults:
  - env_schema
