# Deep RLDC: one double-DQN head per learner type, shared by its agents, torchrl replay.
defaults:
  - dqn_schema
epsilon_start: 1.0
epsilon: 0.05
epsilon_decay: 0.5  # fraction of the training slots
