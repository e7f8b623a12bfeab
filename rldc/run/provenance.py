"""Where a run came from: the package version, the code's git revision and the command line.

:func:`provenance` is what a run summary records. The revision is the checkout's own (the
package must sit at the top of the work tree, so a wheel installed into a virtualenv that lives
inside some other git repository records ``None``, not that repository's revision).
"""

from __future__ import annotations

import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

import rldc

_PACKAGE = Path(rldc.__file__).resolve().parent
_command: list[str] | None = None


def record_command(argv: list[str]) -> None:
    """Record the command line as the user typed it (the CLIs call this before Hydra rewrites
    ``sys.argv``); :func:`provenance` then reports it instead of ``sys.argv``."""
    global _command
    _command = list(argv)


def _git(*args: str) -> str | None:
    try:
        r = subprocess.run(["git", *args], cwd=_PACKAGE, capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return r.stdout.strip() if r.returncode == 0 else None


def git_revision() -> str | None:
    """The checkout's commit (``-dirty`` appended when tracked files differ from it), or None
    when the package is not in a git work tree of its own (a wheel, a tarball, no git)."""
    top = _git("rev-parse", "--show-toplevel")
    if not top or Path(top).resolve() / "rldc" != _PACKAGE:
        return None
    rev = _git("rev-parse", "HEAD")
    if not rev:
        return None
    dirty = _git("status", "--porcelain", "--untracked-files=no")
    return rev + ("-dirty" if dirty else "")


def provenance() -> dict[str, Any]:
    """``{"version": rldc.__version__, "git_revision": str | None, "command": str}``; the
    command is shell-quoted, so it pastes back into a shell."""
    argv = _command if _command is not None else sys.argv
    return {
        "version": rldc.__version__,
        "git_revision": git_revision(),
        "command": shlex.join(argv),
    }
