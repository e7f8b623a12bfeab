"""Reading experiments back (the top of the library; nothing in ``rldc`` imports it).

- :mod:`rldc.analysis.sweeps`: the runs of a sweep, the swept parameter, points and series, CSV
  tables, ablation rows, sweep metadata
- :mod:`rldc.analysis.claims`: the paper's claims and their held / not-held criteria
- :mod:`rldc.analysis.plots`: the figures
- :mod:`rldc.analysis.deviation`: the deviation study, through :mod:`rldc.run.experiment`
- :mod:`rldc.analysis.decomposition`: where the energy goes, per slot and role
- :mod:`rldc.analysis.sensitivity`: fixed swarm against no swarm under the open readings
- :mod:`rldc.analysis.headroom`: the rollout planner over the greedy heuristic
- :mod:`rldc.analysis.calibration`: the demand calibration of the fixed policies

The scripts in ``scripts/`` are thin command lines over these modules.
"""
