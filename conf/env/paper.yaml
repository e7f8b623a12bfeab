# The paper's scenario: Table I with model-spec.md's readings (all keys: rldc/model/scenario.py).
defaults:
  - env_schema
