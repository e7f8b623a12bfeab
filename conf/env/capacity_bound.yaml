# A demand regime where the UAVs' computing capacity binds (the sensitivity study): the
# paper's scenario with 10x the devices (K = 5,000, 8 per small cell) all requesting every slot
# (p_request = 1). A follower computes at most f_F T_hov = 2 Mbit/s x 25 s = 5 tasks a slot and
# holds a cell's 8 requests: overflow_F > 0 under greedy (docs/model.md, "Demand regimes").
defaults:
  - env_schema
K: 5000
p_request: 1.0
