"""Every random stream of a run, derived from the run's ``seed`` (one function per stream).

Streams are independent because each has its own ``numpy.random.SeedSequence`` entropy:

* training episode e: ``SeedSequence([seed, e])`` -> one uint32, the simulator's reset;
* evaluation episode i: ``SeedSequence([EVAL_SEED, i])`` -> one uint32, the same for every run
  (common random numbers across runs);
* rules: ``default_rng([seed, 1])``, the fixed rules and the heuristic guide's draws;
* learners: ``default_rng([seed, 2])``, tabular exploration and tie-breaking;
* evaluation stream j of episode i: ``default_rng([EVAL_SEED, i, j])``, the state the j-th
  policy generator (rules, learners) takes at the start of evaluation episode i;
* decision d's learner: ``SeedSequence([seed, index of d])`` -> one uint32, a DQN head's network
  initialisation and exploration (its replay sampling uses that seed + 0x9E3779B9, derived
  inside ``rldc.learners.dqn.DQNHead``).

The index of a decision is its place in ``rldc.model.decisions.DECISIONS`` (er, ap, lt, dc, ft,
td); a name outside the six gets ``6 + crc32(name)``. Changing any derivation changes every
recorded result: the values are pinned by tests.
"""

from __future__ import annotations

import zlib

import numpy as np

from rldc.model.decisions import DECISIONS

#: Entropy of the evaluation episodes: disjoint from any training seed's streams.
EVAL_SEED = 2**31 - 1


def _uint32(*entropy: int) -> int:
    return int(np.random.SeedSequence(list(entropy)).generate_state(1)[0])


def train_seed(seed: int, episode: int) -> int:
    """Environment seed of training episode ``episode`` of a run with ``seed``."""
    return _uint32(seed, episode)


def eval_seed(i: int) -> int:
    """Environment seed of evaluation episode i (the same for every run: common random numbers)."""
    return _uint32(EVAL_SEED, i)


def rules_rng(seed: int) -> np.random.Generator:
    """The fixed rules' (and heuristic guide's) generator of a run."""
    return np.random.default_rng([seed, 1])


def learners_rng(seed: int) -> np.random.Generator:
    """The learners' shared generator of a run (tabular exploration and tie-breaking)."""
    return np.random.default_rng([seed, 2])


def eval_stream_state(i: int, j: int) -> dict:
    """Bit-generator state the j-th policy generator (0: rules, 1: learners) takes at the start
    of evaluation episode i, so every evaluation is reproducible and independent of training."""
    return np.random.default_rng([EVAL_SEED, i, j]).bit_generator.state


def collect_rules_rng(seed: int, episode: int) -> np.random.Generator:
    """The played policy's generator in collection episode ``episode`` of ``learner=expert``:
    one stream per episode, so the labels do not depend on how the episodes are split among
    processes; tagged apart from the planner's ``[seed, t, j]``."""
    return np.random.default_rng([seed, 1, episode, 0xC011])


def decision_seed(seed: int, name: str) -> int:
    """Seed of one decision's learner (a DQN head): independent streams per decision."""
    idx = DECISIONS.index(name) if name in DECISIONS else 6 + zlib.crc32(name.encode())
    return _uint32(int(seed), idx)
