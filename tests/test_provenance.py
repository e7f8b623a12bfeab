"""What a run records about where it came from: version, revision, command; run files' modes;
an interval printed only where there is one."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import tomllib
from pathlib import Path

import pytest

import rldc
from rldc.run import provenance as P
from rldc.run.stats import interval_text
from rldc.run.writers import RunLogger, write_json_atomic

from .conftest import REPO


def test_version_is_pyprojects() -> None:
    meta = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    assert rldc.__version__ == meta["version"]


def _git(cwd: Path, *args: str) -> str:
    cmd = ["git", "-c", "user.name=t", "-c", "user.email=t@t", *args]
    return subprocess.run(cmd, cwd=cwd, check=True, capture_output=True, text=True).stdout.strip()


def test_git_revision_is_the_checkouts_own_or_none(tmp_path: Path, monkeypatch) -> None:
    loose = tmp_path / "loose" / "rldc"  # a package outside any git work tree
    loose.mkdir(parents=True)
    monkeypatch.setattr(P, "_PACKAGE", loose)
    assert P.git_revision() is None

    repo = tmp_path / "repo"
    (repo / "rldc").mkdir(parents=True)
    (repo / "rldc" / "__init__.py").write_text("")
    _git(repo, "init", "-q")
    _git(repo, "add", "rldc/__init__.py")
    _git(repo, "commit", "-q", "-m", "one")
    head = _git(repo, "rev-parse", "HEAD")
    monkeypatch.setattr(P, "_PACKAGE", repo / "rldc")
    assert P.git_revision() == head
    (repo / "rldc" / "__init__.py").write_text("x = 1\n")
    assert P.git_revision() == head + "-dirty"

    nested = repo / "venv" / "site-packages" / "rldc"  # installed inside another repository
    nested.mkdir(parents=True)
    monkeypatch.setattr(P, "_PACKAGE", nested)
    assert P.git_revision() is None


def test_provenance_records_the_command_shell_quoted(monkeypatch) -> None:
    monkeypatch.setattr(P, "_command", None)
    monkeypatch.setattr("sys.argv", ["rldc-train", "env.K=1000"])
    assert P.provenance()["command"] == "rldc-train env.K=1000"
    P.record_command(["rldc-train", "name=a b", "env=large"])
    got = P.provenance()
    assert set(got) == {"version", "git_revision", "command"}
    assert got["version"] == rldc.__version__
    assert got["command"] == "rldc-train 'name=a b' env=large"


@pytest.mark.parametrize("mask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_run_files_follow_the_umask(tmp_path: Path, mask: int, mode: int) -> None:
    old = os.umask(mask)
    try:
        write_json_atomic(tmp_path / "summary.json", {"a": 1})
        RunLogger(tmp_path, tensorboard=False).close()
    finally:
        os.umask(old)
    for name in ("summary.json", "metrics.csv"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == mode, name


def test_one_value_has_no_interval() -> None:
    assert interval_text(941.2, 0.0, 1) == "941.20 bit/J, no interval (1 episode)"
    assert interval_text(941.2, 12.3, 5) == "941.20 +- 12.30 bit/J over 5 episodes"
    assert interval_text(1.05, 0.01, 3, unit="x greedy", over="seeds") == (
        "1.05 +- 0.01 x greedy over 3 seeds"
    )


def test_summary_records_version_revision_and_command(tmp_path: Path, monkeypatch) -> None:
    from rldc.run.experiment import train

    monkeypatch.setattr(P, "_command", ["rldc-train", "env=tiny", "name=a b"])
    cfg = {"env": {"M": 2, "N": 4, "K": 60, "W": 900.0}, "train": {"episodes": 1, "slots": 5},
           "eval": {"episodes": 1}, "progress": "off", "tensorboard": False}  # fmt: skip
    train(cfg, tmp_path)
    got = json.loads((tmp_path / "summary.json").read_text())
    assert got["version"] == rldc.__version__
    assert got["command"] == "rldc-train env=tiny 'name=a b'"
    assert got["revision"] == P.git_revision()  # None outside a checkout of its own
    assert got["git_revision"] == (got["revision"] or "unknown")  # the older key, kept


def test_no_value_is_not_evaluated() -> None:
    assert interval_text(0.0, 0.0, 0) == "not evaluated (0 episodes)"
