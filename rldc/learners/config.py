"""The learner registry: :data:`LEARNERS`, learner.kind -> its settings dataclass.

A learner is one file under ``rldc/learners/`` holding its settings dataclass
(:class:`rldc.learners.base.LearnerConfig`): at once the Hydra schema of the ``learner`` config
group (``rldc/run/config.py`` registers these very classes), the settings the learner reads, and
the builder of its learner (:meth:`LearnerConfig.make` for a slot learner,
:meth:`LearnerConfig.make_trainer` for a loop learner). :data:`OWN_FILE` names that dataclass
for every kind; its file is imported on first use of :data:`LEARNERS` (by name, so this module
imports no learner module and no learner module imports this one: no circle). The learner
files import torch where it is used, so reading the settings needs no torch.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator, Mapping
from typing import Any

from rldc.learners.base import LearnerConfig, _bad

__all__ = ["LEARNERS", "OWN_FILE", "LearnerConfig", "learner_config"]

#: learner.kind -> its settings dataclass in the learner's own file (``module:Class``), in the
#: order the kinds are listed (``tabular``, the default, first).
OWN_FILE: dict[str, str] = {
    "tabular": "rldc.learners.tabular:TabularConfig",
    "dqn": "rldc.learners.deep:DQNConfig",
    "distilled": "rldc.learners.distilled:DistilledConfig",
    "dqfd": "rldc.learners.dqfd:DQfDConfig",
    "expert": "rldc.learners.expert:ExpertConfig",
    "mappo": "rldc.learners.mappo:MAPPOConfig",
    "qmix": "rldc.learners.qmix:QMIXConfig",
}


class _Registry(Mapping):
    """learner.kind -> its settings dataclass (and Hydra schema): the classes of
    :data:`OWN_FILE`, imported when first asked for."""

    def __init__(self, where: Mapping[str, str]) -> None:
        self._where = where
        self._kinds: dict[str, type[LearnerConfig]] = {}

    def _load(self) -> dict[str, type[LearnerConfig]]:
        if len(self._kinds) != len(self._where):
            for kind, at in self._where.items():
                module, name = at.split(":")
                self._kinds[kind] = getattr(importlib.import_module(module), name)
        return self._kinds

    def __getitem__(self, kind: str) -> type[LearnerConfig]:
        return self._load()[kind]

    def __iter__(self) -> Iterator[str]:
        return iter(self._load())

    def __len__(self) -> int:
        return len(self._load())


#: learner.kind -> its settings (and Hydra schema).
LEARNERS: Mapping[str, type[LearnerConfig]] = _Registry(OWN_FILE)


def learner_config(settings: Mapping[str, Any] | LearnerConfig) -> LearnerConfig:
    """The settings dataclass of a ``learner`` mapping (its ``kind`` picks the class, default
    tabular; missing keys take the defaults). Raises ValueError on an unknown kind or key, or a
    value out of range."""
    if isinstance(settings, LearnerConfig):
        return settings
    d = dict(settings)
    kind = d.get("kind", "tabular")
    if kind not in LEARNERS:
        _bad("kind", kind, " or ".join(LEARNERS))
    return LEARNERS[kind].from_settings(d)
