# Deep RLDC: one double-DQN head per learner type, shared by its agents, torchrl replay.
defaults:
  - dqn_schema
explore:
  epsilon_start: 1.0
  epsilon: 0.05
  decay: 0.5  # fraction of the training slots
