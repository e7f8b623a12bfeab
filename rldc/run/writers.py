"""Run writers: TensorBoard events, a long-format ``metrics.csv`` and atomic JSON files.

One :class:`RunLogger` owns one run directory; the tags it writes are named in
:mod:`rldc.run.metrics`. ``metrics.csv`` has the header ``step,tag,value,wall_time``, one row per
scalar, so tags may appear late and a resumed run (``purge_step``) simply drops the rows at or
after the resume step and appends. :func:`write_json_atomic` writes configs, summaries and
evaluations.

Non-finite numbers are never written: scalars, metrics and JSON values that are NaN or inf
raise ``ValueError`` naming the tag or key.
"""

from __future__ import annotations

import csv
import io
import json
import math
import numbers
import os
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TextIO

import numpy as np

__all__ = [
    "METRICS_CSV",
    "METRICS_HEADER",
    "RunLogger",
    "as_number",
    "custom_scalars_layout",
    "read_metrics_csv",
    "write_json_atomic",
]

METRICS_CSV = "metrics.csv"
METRICS_HEADER = ("step", "tag", "value", "wall_time")


def _umask() -> int:
    """The process umask, read without changing it where /proc allows (no window in which
    another thread's files would be created with a cleared mask)."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _mkstemp(directory: Path, prefix: str) -> tuple[int, str]:
    """``tempfile.mkstemp`` with the mode an ordinary ``open`` gives (0666 less the umask, 0644
    by default): mkstemp creates its files 0600, and they are renamed into place as run files."""
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=prefix, suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())
    except BaseException:
        os.close(fd)
        Path(tmp).unlink(missing_ok=True)
        raise
    return fd, tmp


# --------------------------------------------------------------------------------------------
# scalar helpers


def _is_torch_tensor(value: Any) -> bool:
    torch = sys.modules.get("torch")
    return torch is not None and isinstance(value, torch.Tensor)


def as_number(value: Any) -> float | int | None:
    """Return ``value`` as a python int/float, or None if it is not a scalar number."""
    if _is_torch_tensor(value):
        if value.ndim != 0 or value.is_complex():
            return None
        value = value.item()
    elif isinstance(value, np.ndarray):
        if value.ndim != 0:
            return None
        value = value.item()
    elif isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        return float(value)
    return None


def _finite_scalar(what: str, value: Any) -> float:
    """Convert a scalar to float; ValueError naming ``what`` if not a finite number."""
    number = as_number(value)
    if number is None:
        raise ValueError(f"{what} must be a real number, got {type(value).__name__}")
    number = float(number)
    if not math.isfinite(number):
        raise ValueError(f"{what} is {number}; refusing to log a non-finite value")
    return number


def _check_step(step: Any) -> int:
    number = as_number(step)
    if not isinstance(number, int) or isinstance(step, bool) or number < 0:
        raise ValueError(f"step must be a non-negative integer, got {step!r}")
    return number


def _check_tag(tag: Any) -> str:
    if not isinstance(tag, str) or not tag or tag != tag.strip() or "\n" in tag:
        raise ValueError(f"tag {tag!r} must be a non-empty string without surrounding whitespace")
    return tag


# --------------------------------------------------------------------------------------------
# metrics.csv


def _parse_metrics_csv(path: Path) -> list[tuple[int, str, float, float]]:
    """Rows of a metrics.csv; a partial last line (no trailing newline) is dropped."""
    with open(path, encoding="utf-8", newline="") as f:
        text = f.read()
    if not text:
        return []
    truncated_tail = not text.endswith("\n")
    reader = csv.reader(io.StringIO(text, newline=""))
    header = next(reader, None)
    if header is None or tuple(header) != METRICS_HEADER:
        raise ValueError(
            f"metrics file {path} has header {header}, expected {','.join(METRICS_HEADER)}"
        )
    raw = list(reader)
    rows: list[tuple[int, str, float, float]] = []
    for index, fields in enumerate(raw):
        line = index + 2
        try:
            if len(fields) != 4:
                raise ValueError(f"expected 4 fields, got {len(fields)}")
            rows.append((int(fields[0]), fields[1], float(fields[2]), float(fields[3])))
        except ValueError as exc:
            if truncated_tail and index == len(raw) - 1:
                break
            raise ValueError(f"metrics file {path} line {line} is malformed: {exc}") from None
    return rows


def read_metrics_csv(path: str | Path) -> dict[str, list[tuple[int, float]]]:
    """Read a ``metrics.csv`` (file or run directory) into ``tag -> [(step, value), ...]``.

    Rows keep file order. A partially written last line (a run killed mid-write) is ignored.
    """
    path = Path(path)
    if path.is_dir():
        path = path / METRICS_CSV
    if not path.is_file():
        raise FileNotFoundError(f"metrics file {path} does not exist")
    out: dict[str, list[tuple[int, float]]] = {}
    for step, tag, value, _ in _parse_metrics_csv(path):
        out.setdefault(tag, []).append((step, value))
    return out


# --------------------------------------------------------------------------------------------
# RunLogger


def _flatten_hparams(hparams: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Flatten nested mappings with "." and map values to bool/int/float/str for TensorBoard."""
    flat: dict[str, Any] = {}
    for key, value in hparams.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(_flatten_hparams(value, prefix=f"{name}."))
            continue
        if isinstance(value, bool | np.bool_):
            flat[name] = bool(value)
            continue
        number = as_number(value)
        if number is not None:
            if isinstance(number, float) and not math.isfinite(number):
                raise ValueError(f"hparam {name!r} is {number}; refusing to log a non-finite value")
            flat[name] = number
        elif isinstance(value, str):
            flat[name] = value
        else:
            flat[name] = str(value)
    return flat


class RunLogger:
    """TensorBoard events + ``metrics.csv`` for one run directory.

    ``purge_step=s`` marks a resumed run: TensorBoard hides the interrupted run's events at
    step >= s and ``metrics.csv`` keeps only rows with step < s before appending. Without it a
    fresh ``metrics.csv`` is started. ``tensorboard=False`` writes only the CSV.
    """

    def __init__(
        self,
        out_dir: str | Path,
        *,
        purge_step: int | None = None,
        tensorboard: bool = True,
    ) -> None:
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.csv_path = self.out_dir / METRICS_CSV
        if purge_step is not None:
            purge_step = _check_step(purge_step)
        self.purge_step = purge_step
        self._closed = False
        self._last: dict[str, tuple[int, float]] = {}
        self._last_step: int | None = None

        kept: list[tuple[int, str, float, float]] = []
        if purge_step is not None and self.csv_path.exists():
            kept = [row for row in _parse_metrics_csv(self.csv_path) if row[0] < purge_step]
        self._rewrite_csv(kept)
        for step, tag, value, _ in kept:
            self._remember(step, tag, value)
        self._csv_file: TextIO = open(self.csv_path, "a", encoding="utf-8", newline="")
        self._csv = csv.writer(self._csv_file, lineterminator="\n")

        self._writer: Any = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(log_dir=str(self.out_dir), purge_step=purge_step)

    # ---- internals
    def _rewrite_csv(self, rows: list[tuple[int, str, float, float]]) -> None:
        fd, tmp = _mkstemp(self.out_dir, f".{METRICS_CSV}.")
        try:
            with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
                writer = csv.writer(f, lineterminator="\n")
                writer.writerow(METRICS_HEADER)
                writer.writerows((s, t, repr(v), repr(w)) for s, t, v, w in rows)
            os.replace(tmp, self.csv_path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    def _remember(self, step: int, tag: str, value: float) -> None:
        self._last[tag] = (step, value)
        if self._last_step is None or step > self._last_step:
            self._last_step = step

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"RunLogger for {self.out_dir} is closed")

    @property
    def writer(self) -> Any:
        """The underlying ``SummaryWriter`` (None with ``tensorboard=False``)."""
        return self._writer

    @property
    def last_step(self) -> int | None:
        """Largest step logged so far (including rows kept on resume), or None."""
        return self._last_step

    # ---- public API
    def scalars(self, step: int, values: Mapping[str, Any]) -> None:
        """Log one TensorBoard scalar per tag and one ``metrics.csv`` row per tag at ``step``.

        All values are validated first, so a bad value writes nothing.
        """
        self._check_open()
        step = _check_step(step)
        checked = [
            (_check_tag(tag), _finite_scalar(f"scalar {tag!r}", value))
            for tag, value in values.items()
        ]
        wall_time = time.time()
        for tag, value in checked:
            self._csv.writerow((step, tag, repr(value), repr(wall_time)))
            if self._writer is not None:
                self._writer.add_scalar(tag, value, step, walltime=wall_time)
            self._remember(step, tag, value)

    def hparams(
        self,
        hparams: Mapping[str, Any],
        metrics: Mapping[str, Any],
        *,
        step: int | None = None,
    ) -> None:
        """Add a TensorBoard HParams entry for this run (written into this run's directory).

        Nested ``hparams`` are flattened with "."; values other than bool/int/float/str become
        ``str`` (torch's summary stores bools as 0/1). ``metrics`` are logged as scalars at
        ``step`` (default: the last step logged, else 0), skipping a tag already logged with the
        same value at that step; the HParams dashboard shows each metric tag's latest value.
        """
        self._check_open()
        flat = _flatten_hparams(hparams)
        step = _check_step(step if step is not None else (self._last_step or 0))
        metric_values = {
            _check_tag(tag): _finite_scalar(f"metric {tag!r}", value)
            for tag, value in metrics.items()
        }
        if self._writer is not None:
            from torch.utils.tensorboard.summary import hparams as hparams_summary

            exp, ssi, sei = hparams_summary(flat, metric_values)
            for summary in (exp, ssi, sei):
                self._writer.file_writer.add_summary(summary, step)
        fresh = {t: v for t, v in metric_values.items() if self._last.get(t) != (step, v)}
        if fresh:
            self.scalars(step, fresh)

    def text(self, tag: str, text: str, step: int = 0) -> None:
        """Log a text (markdown) entry to TensorBoard (nothing with ``tensorboard=False``)."""
        self._check_open()
        tag = _check_tag(tag)
        if self._writer is not None:
            self._writer.add_text(tag, str(text), _check_step(step))

    def flush(self) -> None:
        """Flush the CSV file and the TensorBoard event file."""
        if self._closed:
            return
        self._csv_file.flush()
        if self._writer is not None:
            self._writer.flush()

    def close(self) -> None:
        """Flush and close; further logging raises RuntimeError. Safe to call twice."""
        if self._closed:
            return
        self.flush()
        self._closed = True
        self._csv_file.close()
        if self._writer is not None:
            self._writer.close()

    def __enter__(self) -> RunLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def custom_scalars_layout(writer_or_logger: Any, layout: Mapping[str, Mapping[str, Any]]) -> None:
    """Add a TensorBoard Custom Scalars layout ``{category: {chart title: [tag regexes]}}``.

    Every chart is a Multiline chart. Accepts a ``RunLogger`` (no-op with
    ``tensorboard=False``) or a ``SummaryWriter``. Call once per writer.
    """
    writer = (
        writer_or_logger.writer if isinstance(writer_or_logger, RunLogger) else writer_or_logger
    )
    converted: dict[str, dict[str, list[Any]]] = {}
    for category, charts in layout.items():
        if not isinstance(charts, Mapping):
            raise ValueError(f"custom scalars category {category!r} must map chart titles to tags")
        converted[str(category)] = {}
        for title, tags in charts.items():
            if isinstance(tags, str) or not isinstance(tags, Sequence) or not tags:
                raise ValueError(
                    f"custom scalars chart {category!r}/{title!r} needs a non-empty list of tag "
                    f"regexes, got {tags!r}"
                )
            converted[str(category)][str(title)] = ["Multiline", [str(t) for t in tags]]
    if writer is None:
        return
    writer.add_custom_scalars(converted)


# --------------------------------------------------------------------------------------------
# JSON


def _jsonable(value: Any, where: str) -> Any:
    """Plain JSON data from ``value``; ValueError/TypeError naming the key path ``where``."""
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, Mapping):
        out = {}
        for key, item in value.items():
            if isinstance(key, np.generic):
                key = key.item()
            if not isinstance(key, str | int | float | bool) and key is not None:
                raise TypeError(f"key {key!r} at {where or '<root>'} is not a JSON key")
            out[key] = _jsonable(item, f"{where}.{key}" if where else str(key))
        return out
    if _is_torch_tensor(value):
        value = value.detach().cpu().numpy()
    if isinstance(value, np.ndarray):
        value = value.item() if value.ndim == 0 else value.tolist()
    if isinstance(value, list | tuple):
        return [_jsonable(item, f"{where}[{i}]") for i, item in enumerate(value)]
    if isinstance(value, Path):
        return str(value)
    number = as_number(value)
    if number is not None:
        if isinstance(number, float) and not math.isfinite(number):
            raise ValueError(f"{where or '<root>'} is {number}; refusing to write it to JSON")
        return number
    raise TypeError(f"{where or '<root>'} has type {type(value).__name__}, not JSON serialisable")


def write_json_atomic(path: str | Path, data: Mapping[str, Any], *, indent: int | None = 2) -> None:
    """Write ``data`` as JSON atomically (temp file in the same dir, fsync, ``os.replace``).

    numpy/torch scalars and arrays are converted; NaN/inf raise ValueError naming the key path
    (e.g. ``eval.ee[3]``) before anything is written.
    """
    path = Path(path)
    text = json.dumps(_jsonable(data, ""), allow_nan=False, indent=indent) + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _mkstemp(path.parent, f".{path.name}.")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
