# RLDC (Algorithm 1): all six decisions learned.
defaults:
  - algo_schema
name: rldc
