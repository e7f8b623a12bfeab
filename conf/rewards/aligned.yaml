# Beyond the paper: rewards that move with the objective (docs/deep.md): swarm efficiency
# (with the return flight) for ER and LT, AP per placement, the follower's own efficiency with
# what delegation changes for DC, FT and TD.
defaults:
  - rewards_schema
name: aligned
er: swarm
ap: since_placement
lt: swarm
dc: follower
ft: follower
td: follower
