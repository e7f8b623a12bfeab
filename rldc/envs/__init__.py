"""Environments: the batched simulator core and its faces (PettingZoo here; no torch import)."""

from rldc.envs.pettingzoo import RLDCParallelEnv, parallel_env

__all__ = ["RLDCParallelEnv", "parallel_env"]
