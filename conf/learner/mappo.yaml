# MAPPO / IPPO on the TorchRL face (rldc/learners/mappo.py, docs/marl.md): one actor per (group,
# decision) shared by the group's agents, a critic per group on the global state (centralised:
# MAPPO) or each agent's observation (decentralised: IPPO); a rollout of whole episodes, GAE,
# clipped PPO epochs.
defaults:
  - mappo_schema
