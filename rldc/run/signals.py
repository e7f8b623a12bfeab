"""SIGINT/SIGTERM during training: checkpoint after the current unit, then stop."""

from __future__ import annotations

import signal
import threading
from pathlib import Path
from typing import Any


class Interrupted(RuntimeError):
    """Training stopped on SIGINT/SIGTERM after checkpointing; ``exit_code`` is 128 + signal."""

    def __init__(self, signum: int, episode: int, out: Path, unit: str = "episode") -> None:
        self.signum, self.episode, self.out = signum, episode, out
        self.exit_code = 128 + signum
        name = signal.Signals(signum).name
        super().__init__(f"{name}: stopped after {unit} {episode}, checkpoint in {out}")


class StopSignals:
    """SIGINT/SIGTERM set a flag (the run checkpoints after the current unit of work: an
    episode, a shard, a fit; then stops); a second SIGINT stops at once. Only installed in the
    main thread; restored on exit."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict[int, Any] = {}

    def install(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        if self.signum is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.signum = signum
        import logging

        logging.getLogger("rldc").warning(
            "%s: checkpointing after this unit of work (Ctrl-C again to stop at once, keeping the "
            "last checkpoint)",
            signal.Signals(signum).name,
        )

    def restore(self) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()
