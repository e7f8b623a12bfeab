"""rldc: energy-efficient UAV-swarm mobile edge computing with dynamic clustering and scheduling.

``rldc.__version__`` is the project's version, defined once in ``pyproject.toml``: a source
checkout reads it there (an editable install's metadata keeps the version it was installed
with), an installed package from its metadata (:mod:`importlib.metadata`).
"""

from __future__ import annotations

from pathlib import Path


def _version() -> str:
    pyproject = Path(__file__).resolve().parent.parent / "pyproject.toml"
    if pyproject.is_file():
        import tomllib

        try:
            project = tomllib.loads(pyproject.read_text(encoding="utf-8")).get("project", {})
        except (OSError, tomllib.TOMLDecodeError):
            project = {}
        if project.get("name") == "rldc" and isinstance(project.get("version"), str):
            return project["version"]
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("rldc")
    except PackageNotFoundError:  # a copy of the package outside any checkout or install
        return "0+unknown"


__version__ = _version()
