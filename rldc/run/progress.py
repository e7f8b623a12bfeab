"""The progress bar of a training run.

:class:`Progress` shows a tqdm bar on an interactive terminal and otherwise emits a plain log
line (logger ``"rldc"``) every few updates. Set ``RLDC_PROGRESS=0`` or ``1`` to force it off
or on; in a Hydra multirun the bar is off automatically (callers may also pass
``enabled=False``). Non-finite values show as ``n/a``.
"""

from __future__ import annotations

import logging
import math
import os
import sys
from collections.abc import Mapping
from typing import Any, TextIO

from rldc.run.writers import as_number

__all__ = ["PROGRESS_ENV", "Progress", "format_value"]

PROGRESS_ENV = "RLDC_PROGRESS"

_log = logging.getLogger("rldc")


def format_value(value: Any) -> str:
    """Compact text for a progress value: ~4 significant digits, ``n/a`` for NaN/inf."""
    if isinstance(value, str):
        return value
    number = as_number(value)
    if number is None:
        return str(value)
    if isinstance(number, int):
        return str(number)
    if not math.isfinite(number):
        return "n/a"
    magnitude = abs(number)
    if magnitude == 0.0:
        return "0"
    if 1e-3 <= magnitude < 1e6:
        decimals = max(0, 3 - math.floor(math.log10(magnitude)))
        text = f"{number:.{decimals}f}"
        if "." in text:
            text = text.rstrip("0").rstrip(".")
        return text
    return f"{number:.3e}"


def _in_hydra_multirun() -> bool:
    if "hydra" not in sys.modules:
        return False
    try:
        from hydra.core.hydra_config import HydraConfig
        from hydra.types import RunMode

        return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN
    except Exception:  # noqa: BLE001 - detection is best effort
        return False


def _progress_env() -> bool | None:
    raw = os.environ.get(PROGRESS_ENV, "").strip().lower()
    if raw == "":
        return None
    if raw in ("1", "true", "yes", "on"):
        return True
    if raw in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"environment variable {PROGRESS_ENV}={raw!r} must be 0 or 1")


class Progress:
    """Progress reporter: tqdm bar when enabled, else a log line every ``every`` updates.

    ``enabled=None`` resolves to: ``RLDC_PROGRESS`` (0/1) if set, else off in a Hydra multirun,
    else ``stream.isatty()``. Postfix values passed to :meth:`update` are kept (latest per key)
    and shown as ``key=value`` with optional ``units`` (e.g. ``{"ee": "bit/J"}``), giving lines
    like ``episode 20/200 ee=312.5 bit/J`` on logger ``"rldc"`` at INFO.
    """

    def __init__(
        self,
        total: int,
        *,
        enabled: bool | None = None,
        desc: str = "",
        every: int = 10,
        stream: TextIO | None = None,
        units: Mapping[str, str] | None = None,
    ) -> None:
        if int(total) < 0:
            raise ValueError(f"Progress total must be >= 0, got {total}")
        if int(every) < 1:
            raise ValueError(f"Progress every must be >= 1, got {every}")
        self.total = int(total)
        self.desc = desc
        self.every = int(every)
        self.units = dict(units or {})
        self.n = 0
        self.postfix: dict[str, Any] = {}
        self._stream = stream if stream is not None else sys.stderr
        self._logged_at: int | None = None
        self._closed = False
        if enabled is None:
            enabled = _progress_env()
        if enabled is None:
            isatty = getattr(self._stream, "isatty", None)
            enabled = (not _in_hydra_multirun()) and bool(isatty and isatty())
        self.enabled = bool(enabled)
        self._bar: Any = None
        if self.enabled:
            from tqdm import tqdm

            self._bar = tqdm(
                total=self.total, desc=desc or None, file=self._stream, dynamic_ncols=True
            )

    def postfix_text(self) -> str:
        """The current postfix as ``k=v unit`` pairs."""
        parts = []
        for key, value in self.postfix.items():
            unit = self.units.get(key)
            text = format_value(value)
            parts.append(f"{key}={text} {unit}" if unit and text != "n/a" else f"{key}={text}")
        return " ".join(parts)

    def line(self) -> str:
        """The plain progress line, e.g. ``episode 20/200 ee=312.5 bit/J``."""
        head = f"{self.desc} {self.n}/{self.total}" if self.desc else f"{self.n}/{self.total}"
        post = self.postfix_text()
        return f"{head} {post}" if post else head

    def _emit(self) -> None:
        self._logged_at = self.n
        _log.info("%s", self.line())

    def update(self, n: int = 1, **postfix: Any) -> None:
        """Advance by ``n`` and merge ``postfix`` values into the display."""
        if self._closed:
            raise RuntimeError(f"Progress {self.desc!r} is closed")
        before = self.n
        self.n += int(n)
        self.postfix.update(postfix)
        if self._bar is not None:
            if postfix:
                self._bar.set_postfix_str(self.postfix_text(), refresh=False)
            self._bar.update(int(n))
        elif self.n // self.every > before // self.every or (self.n >= self.total > before):
            self._emit()

    def close(self) -> None:
        """Finish: close the bar, or log the final line if it was not logged yet."""
        if self._closed:
            return
        self._closed = True
        if self._bar is not None:
            self._bar.close()
        elif self._logged_at != self.n:
            self._emit()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
