"""Run directories: the files a run writes, whether a directory holds one, resume checks.

Nothing here trains or evaluates; :mod:`rldc.run.experiment` drives a run through these checks
before anything is written.
"""

from __future__ import annotations

import errno
import glob
import os
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from rldc.run import checkpoint as ckpt
from rldc.run.config import ConfigError, flat_layout, upgrade

CHECKPOINT = "checkpoint.pt"
SUMMARY = "summary.json"
CONFIG = "config.json"
# Run settings that may change when a run is resumed or re-evaluated.
RESUMABLE_KEYS = (
    "train.episodes", "train.resume", "train.overwrite", "train.checkpoint_every",
    "train.log_every", "eval", "name", "progress", "tensorboard", "device", "threads",
)  # fmt: skip
# The files a run writes (removed by train.overwrite=true); Hydra's .hydra/ and log are the CLI's.
RUN_FILES = (CHECKPOINT, CHECKPOINT + ".tmp", SUMMARY, CONFIG, "metrics.csv",
             "events.out.tfevents.*", "eval_*.json", "replay*", "heads.pt",
             ".heads.pt.tmp", "labels.npz", ".labels.npz.tmp.npz")  # fmt: skip


class RunError(RuntimeError):
    """A run cannot start, resume or continue (one line, naming the directory and the fix)."""


def is_run(directory: str | Path) -> bool:
    """Whether ``directory`` already holds an rldc run (a config, checkpoint or summary)."""
    d = Path(directory)
    return any((d / name).exists() for name in (CONFIG, CHECKPOINT, SUMMARY))


def clear_run(directory: str | Path) -> None:
    """Remove the files of a run (``RUN_FILES``) from ``directory``; other files stay."""
    d = Path(directory)
    for pattern in RUN_FILES:
        for p in glob.glob(str(d / glob.escape(pattern).replace("[*]", "*"))):
            if os.path.isdir(p) and not os.path.islink(p):
                shutil.rmtree(p)
            else:
                os.unlink(p)


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mapping -> ``{"a.b.c": value}``; lists become tuples (hashable). Used to compare
    configs (:func:`config_diff`) and to group the runs of a sweep (:mod:`rldc.analysis.sweeps`)."""
    out: dict[str, Any] = {}
    for k, v in tree.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, key + "."))
        elif isinstance(v, list):
            out[key] = tuple(v)
        else:
            out[key] = v
    return out


def _ignored(key: str, ignore: Sequence[str]) -> bool:
    return any(key == i or key.startswith(i + ".") for i in ignore)


def config_diff(
    run: Mapping[str, Any], now: Mapping[str, Any], ignore: Sequence[str] = RESUMABLE_KEYS
) -> list[str]:
    """``["env.K: 500 in the run, 100 now", ...]`` for every differing key not in ``ignore``."""
    a, b = flatten(run), flatten(now)
    out = []
    for key in sorted(set(a) | set(b)):
        if _ignored(key, ignore) or a.get(key, "<unset>") == b.get(key, "<unset>"):
            continue
        was, now_ = (_shown(x.get(key, "<unset>")) for x in (a, b))
        out.append(f"{key}: {was} in the run, {now_} now")
    return out


def _shown(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value  # as the config writes it


def check_resume(run_dir: str | Path, c: Mapping[str, Any]) -> tuple[dict, dict]:
    """Load ``run_dir``'s checkpoint for config ``c``; RunError (one line) when it is not a run
    or when a setting that a resume must keep differs. Reads only."""
    run = Path(run_dir)
    if not run.is_dir():
        raise RunError(f"cannot resume {run}: no such directory")
    if not (run / CHECKPOINT).exists():
        what = "holds no checkpoint yet" if is_run(run) else "is not an rldc run (no checkpoint)"
        raise RunError(f"cannot resume {run}: it {what}")
    meta, payload = ckpt.load_checkpoint(run / CHECKPOINT)
    if meta.get("fingerprint") != run_meta(c)["fingerprint"]:
        saved = meta.get("config")
        if saved is None and (run / CONFIG).exists():
            import json

            saved = json.loads((run / CONFIG).read_text())
        diff = config_diff(upgrade(saved), c) if saved is not None else []
        detail = "; ".join(diff) if diff else "the run's settings differ from these"
        raise RunError(f"cannot resume {run}: {detail}")
    return meta, payload


def resume_command(out: str | Path) -> str:
    """The shell command that continues the run in ``out``."""
    import shlex

    return f"rldc-train train.resume={shlex.quote(str(out))}"


def eval_command(out: str | Path) -> str:
    """The shell command that evaluates the run in ``out``."""
    import shlex

    return f"rldc-eval run={shlex.quote(str(out))}"


def check_writable(directory: str | Path) -> None:
    """RunError when ``directory`` (or its nearest existing parent) cannot be written."""
    d = Path(directory).absolute()
    probe = d
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not os.access(probe, os.W_OK | os.X_OK):
        raise RunError(f"cannot write to {d}: {probe} is read-only")


def os_error_line(err: OSError) -> str:
    """One line for an OSError: what failed on which file (``No space left on device: ...``)."""
    what = err.strerror or str(err)
    if err.errno == errno.ENOSPC:
        what = "no space left on device"
    where = f" writing {err.filename}" if err.filename else ""
    return f"{what}{where}"


def git_revision() -> str:
    """The checkout's git revision (with '-dirty' when tracked files differ), or 'unknown'
    (:func:`rldc.run.provenance.git_revision`, as summary.json's ``git_revision`` records it)."""
    from rldc.run.provenance import git_revision as revision

    return revision() or "unknown"


def resolve_device(name: str) -> str:
    """'auto' -> 'cuda' when available, else 'cpu'; 'cuda' without CUDA raises ConfigError."""
    import torch

    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError(
            "device='cuda': CUDA is not available here (torch "
            f"{torch.__version__}, {torch.cuda.device_count()} GPUs); use device=cpu or device=auto"
        )
    if name != "auto":
        return name
    return "cuda" if torch.cuda.is_available() else "cpu"


def run_meta(c: dict[str, Any]) -> dict[str, Any]:
    """Checkpoint metadata: the fingerprint of the settings a resumed run must share, taken in
    the flat layout (:func:`rldc.run.config.flat_layout`) whichever layout ``c`` has."""
    return {"fingerprint": ckpt.config_fingerprint(flat_layout(c), ignore=RESUMABLE_KEYS)}
