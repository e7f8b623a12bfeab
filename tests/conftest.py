"""Shared fixtures: a tiny-config composer (BenchMARL style) for the Hydra app."""

from __future__ import annotations

import importlib.util
import os
import sys
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hypothesis import HealthCheck, settings
from omegaconf import DictConfig

import rldc.cli.train  # noqa: F401  (registers the schemas and the output-path resolver)

# Hypothesis: derandomized always (every run, in CI and locally, draws the same examples, so a
# suite that passed once keeps passing and a failure reproduces from the test name alone; no
# example database either). ``HYPOTHESIS_PROFILE=explore`` draws fresh random examples for a
# local bug hunt (a failure then prints the blob to reproduce it with ``@reproduce_failure``).
settings.register_profile(
    "ci",
    derandomize=True,
    database=None,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile(
    "explore", deadline=None, print_blob=True, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

CONF_DIR = str(Path(__file__).resolve().parent.parent / "conf")
REPO = Path(__file__).resolve().parent.parent


def load_script(name: str) -> ModuleType:
    """``scripts/<name>.py`` imported as module ``name`` (registered in ``sys.modules``, which
    dataclasses defined in a script need)."""
    spec = importlib.util.spec_from_file_location(name, REPO / "scripts" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


TINY = [
    "env=tiny",
    "train.episodes=3",
    "train.slots=10",
    "eval.episodes=2",
    "eval.every=2",
    "progress=off",
]


@pytest.fixture
def make_cfg() -> Callable[..., DictConfig]:
    """compose(overrides) with Hydra's global state cleared around each call."""

    def _compose(*overrides: str, tiny: bool = True) -> DictConfig:
        GlobalHydra.instance().clear()
        try:
            with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
                return compose("config", overrides=[*(TINY if tiny else []), *overrides])
        finally:
            GlobalHydra.instance().clear()

    return _compose
