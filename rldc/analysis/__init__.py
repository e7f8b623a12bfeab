"""Reading experiments back (the top of the library; nothing in ``rldc`` imports it).

- :mod:`rldc.analysis.stats`: statistics over seeds (the one Student-t interval, from
  :mod:`rldc.run.stats`; Welch, paired, Spearman)
- :mod:`rldc.analysis.sweeps`: the runs of a sweep, the swept parameter, points and series, CSV
  tables, ablation rows, sweep metadata
- :mod:`rldc.analysis.claims`: the paper's claims and their held / not-held criteria
- :mod:`rldc.analysis.plots`: the figures
- :mod:`rldc.analysis.deviation`: the deviation study, through :mod:`rldc.run.experiment`

Shared by ``scripts/plot.py``, ``report.py``, ``ablate.py``, ``deviation.py`` and the others.
"""
