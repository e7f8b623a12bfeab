# As printed: eq. (18)-(22) and r^DC = E^effi (the tabular reproduction uses these).
defaults:
  - rewards_schema
name: paper
er: printed
ap: cumulative
lt: printed
dc: team
ft: printed
td: swarm
