"""Test helper: ``python tests/crash_train.py N <rldc-train overrides>`` is ``rldc-train`` killed
right after training episode N (``os._exit(3)``, as a SIGKILL would: after that episode's
checkpoint when one was due, before anything else is written).

The hook lives here, not in the package: it wraps :func:`rldc.run.seeds.train_seed`, which the
training loop calls once at the start of every episode (and :func:`rldc.run.experiment.build`
once for episode 0), and exits when episode N (0-based: the N+1-th) is about to start.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # the tree under test

from rldc.run import seeds  # noqa: E402


def install(after: int) -> None:
    """Exit with status 3 when training episode ``after`` (0-based, >= 1) is about to start."""
    if after < 1:
        raise ValueError(f"crash_train: N={after} must be >= 1")
    seed_of = seeds.train_seed

    def train_seed(seed: int, episode: int) -> int:
        if episode == after:
            os._exit(3)
        return seed_of(seed, episode)

    seeds.train_seed = train_seed


if __name__ == "__main__":
    install(int(sys.argv[1]))
    from rldc.cli.train import main

    sys.argv = ["rldc-train", *sys.argv[2:]]
    main()
