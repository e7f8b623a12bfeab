# Beyond the paper: every decision is rewarded with the slot's E^effi (AP per placement).
defaults:
  - rewards_schema
name: team
er: team
ap: since_placement
lt: team
dc: team
ft: team
td: team
