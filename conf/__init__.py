"""The Hydra config groups; the build maps this directory to the package `rldc.conf`, so a clone
(editable install) and the wheel both reach the yamls as `importlib.resources.files("rldc.conf")`.
"""
