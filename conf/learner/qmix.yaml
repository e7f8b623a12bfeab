# QMIX / VDN on the TorchRL face (rldc/learners/qmix.py, docs/marl.md): one Q-network per (group,
# decision) shared by the group's agents, every agent's decision mixed into the team's Q
# (qmix: monotonic hypernetwork mixer on the global state; vdn: the sum); replay, TD(0), Polyak
# targets, epsilon-greedy over the valid actions.
defaults:
  - qmix_schema
explore:
  epsilon_start: 1.0
  epsilon: 0.05
  decay: 0.5  # fraction of the rollouts
