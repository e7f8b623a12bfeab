"""What ``rldc-train -m`` leaves in a sweep folder besides its jobs.

:class:`SweepTimer` (a Hydra callback) writes ``<sweep dir>/sweep_timing.json`` (:data:`TIMING`),
read back by :func:`rldc.analysis.sweeps.sweep_meta` for the wall clock of the whole sweep;
:func:`write_sweep_table` writes ``<sweep dir>/sweep_table.md`` (:data:`TABLE`), one row a job.
"""

from __future__ import annotations

import json
import socket
import time
from pathlib import Path
from typing import Any

import yaml

try:  # hydra is a dependency of the project; the callback base is only a convenience
    from hydra.experimental.callback import Callback as _HydraCallback
except ImportError:  # pragma: no cover
    _HydraCallback = object  # type: ignore[assignment,misc]

TIMING = "sweep_timing.json"
TABLE = "sweep_table.md"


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


def _job_dirs(sweep_dir: Path) -> dict[tuple[str, ...], Path]:
    """Job folders by the overrides Hydra recorded for them (``.hydra/overrides.yaml``); where
    two folders hold the same overrides the newer wins."""
    found: dict[tuple[str, ...], Path] = {}
    paths = sorted(sweep_dir.glob("*/.hydra/overrides.yaml"), key=lambda p: p.stat().st_mtime)
    for path in paths:
        try:
            found[tuple(yaml.safe_load(path.read_text()) or ())] = path.parent.parent
        except (OSError, yaml.YAMLError):
            continue
    return found


def _result(job_dir: Path | None) -> str:
    from rldc.run.stats import interval_text

    if job_dir is None:
        return "no result (the job did not start)"
    failed = job_dir / "failed.txt"
    if failed.exists():
        return "failed: " + failed.read_text().strip()
    try:
        s = json.loads((job_dir / "summary.json").read_text())
        return interval_text(s["eval_ee_mean"], s["eval_ee_ci95"], s["eval_episodes"])
    except (OSError, ValueError, KeyError):
        return "no result (no summary.json)"


def write_sweep_table(sweep_dir: str | Path, jobs: list[list[str]]) -> str:
    """Write ``<sweep dir>/sweep_table.md``: per job its number, the overrides that differ
    between jobs and its evaluation E^effi (mean +- Student-t 95% half-width over its
    evaluation episodes); returns the table's text. The overrides every job shares head it."""
    sweep_dir = Path(sweep_dir)
    common = [o for o in jobs[0] if all(o in job for job in jobs)] if jobs else []
    dirs = _job_dirs(sweep_dir) if sweep_dir.is_dir() else {}
    lines = [
        f"Sweep {sweep_dir}: {len(jobs)} job(s); every job: {' '.join(common) or '(nothing)'}",
        "",
        "| job | overrides | eval E^effi (bit/J), mean +- 95% CI over evaluation episodes |",
        "|---|---|---|",
    ]
    for i, job in enumerate(jobs):
        shown = " ".join(o for o in job if o not in common) or "(none)"
        job_dir = dirs.get(tuple(job))
        if job_dir is None:  # overrides not recorded: the job's folder by its number
            job_dir = next(iter(sorted(sweep_dir.glob(f"{i}_*"))), None) if dirs else None
        lines.append(f"| {i} | {shown} | {_result(job_dir)} |")
    text = "\n".join(lines) + "\n"
    try:
        sweep_dir.mkdir(parents=True, exist_ok=True)
        (sweep_dir / TABLE).write_text(text)
    except OSError:
        pass
    return text
