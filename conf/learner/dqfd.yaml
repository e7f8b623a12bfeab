# DQN from the expert's start (rldc/learners/dqfd.py, docs/expert.md): double-DQN heads started
# from a learner=expert run's heads and fine-tuned by TD with its labels as demonstrations
# (DQfD's large-margin loss). Use with algo=distilled (the decisions without a head follow
# greedy's rules) and learner.start=<expert run directory>.
defaults:
  - dqfd_schema
explore:
  epsilon_start: 0.05  # the start is a good policy: little exploration
  epsilon: 0.05
  decay: 0.5
