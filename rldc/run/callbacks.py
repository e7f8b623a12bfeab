"""Hydra callbacks of ``rldc-train -m``: :class:`SweepTimer` times a sweep.

Its file, ``<sweep dir>/sweep_timing.json`` (:data:`TIMING`), is read back by
:func:`rldc.analysis.sweeps.sweep_meta` for the wall clock of the whole sweep.
"""

from __future__ import annotations

import json
import socket
import time
from pathlib import Path
from typing import Any

try:  # hydra is a dependency of the project; the callback base is only a convenience
    from hydra.experimental.callback import Callback as _HydraCallback
except ImportError:  # pragma: no cover
    _HydraCallback = object  # type: ignore[assignment,misc]

TIMING = "sweep_timing.json"


class SweepTimer(_HydraCallback):  # type: ignore[misc,valid-type]
    """Hydra callback: writes ``<sweep dir>/sweep_timing.json`` (start, end, wall clock, launcher).

    Enabled by the presets: ``hydra.callbacks.sweep_timer._target_:
    rldc.run.callbacks.SweepTimer``.
    """

    def __init__(self) -> None:
        self.t0 = time.time()

    def _write(self, config: Any, **extra: Any) -> None:
        try:
            sweep = Path(str(config.hydra.sweep.dir))
            launcher = str(config.hydra.launcher.get("_target_", ""))
        except Exception:  # noqa: BLE001 - timing is best effort, never fail a sweep
            return
        sweep.mkdir(parents=True, exist_ok=True)
        data = {"start": self.t0, "host": socket.gethostname(), "launcher": launcher, **extra}
        try:
            (sweep / TIMING).write_text(json.dumps(data, indent=2))
        except OSError:
            pass

    def on_multirun_start(self, config: Any, **kwargs: Any) -> None:
        self.t0 = time.time()
        self._write(config, end=None, wall_s=None)

    def on_multirun_end(self, config: Any, **kwargs: Any) -> None:
        end = time.time()
        self._write(config, end=end, wall_s=end - self.t0)
