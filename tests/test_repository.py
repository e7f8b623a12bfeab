"""The repository a new user clones: license, citation, changelog, contributing guide, and docs
that point only inside the repository."""

from __future__ import annotations

import re
import tomllib

import pytest
import yaml

from .conftest import REPO

CHECKS = (
    'python3.11 -m venv .venv && . .venv/bin/activate && pip install -c constraints.txt -e ".[dev]"'
    " && ruff check . && ruff format --check . && pytest"
)


def test_license_is_the_mit_license_pyproject_declares() -> None:
    meta = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    assert meta["license"] == {"text": "MIT"}
    text = (REPO / "LICENSE").read_text()
    assert text.startswith("MIT License") and "WITHOUT WARRANTY OF ANY KIND" in text


def test_citation_cites_the_software_and_the_paper() -> None:
    cff = yaml.safe_load((REPO / "CITATION.cff").read_text())
    meta = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    assert cff["cff-version"] == "1.2.0" and cff["type"] == "software"
    assert cff["version"] == meta["version"] and cff["license"] == "MIT" and cff["authors"]
    (paper,) = cff["references"]
    assert paper["title"] == (
        "Energy-Efficient UAV Swarm Assisted MEC with Dynamic Clustering and Scheduling"
    )
    assert paper["year"] == 2024 and "WCNC" in paper["conference"]["name"]


def test_changelog_and_contributing() -> None:
    assert "## [Unreleased]" in (REPO / "CHANGELOG.md").read_text()
    text = (REPO / "CONTRIBUTING.md").read_text()
    for heading in ("## Add a learner", "## Add a scenario parameter",
                    "## Add an experiment preset", "## Set up and run the checks"):  # fmt: skip
        assert heading in text, heading
    assert CHECKS in text


def test_readme_and_contributing_run_exactly_what_ci_runs() -> None:
    ci = (REPO / ".ci" / "run").read_text()
    assert CHECKS in ci
    assert CHECKS in (REPO / "README.md").read_text()


def test_nothing_points_outside_the_repository() -> None:
    outside = re.compile(r"shared/|model-spec|\]\(\.\./|`\.\./|\s\.\./")
    pages = [REPO / "README.md", REPO / "CONTRIBUTING.md", *sorted((REPO / "docs").glob("*.md"))]
    bad = [
        f"{p.relative_to(REPO)}:{i}: {line.strip()}"
        for p in pages
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if outside.search(line)
    ]
    assert not bad, "\n".join(bad)
    for p in pages:  # relative links resolve inside the repository
        for target in re.findall(r"\]\(([^)#:]+)\)", p.read_text()):
            assert (p.parent / target).resolve().is_relative_to(REPO), (p, target)
            assert (p.parent / target).exists(), (p, target)


# Prefixes the equations table of docs/model.md uses for the code it names.
_DOC_NAMESPACES = {
    "physics": "rldc.model.physics",
    "motion": "rldc.sim.motion",
    "demand": "rldc.sim.demand",
    "service": "rldc.sim.service",
    "tables": "rldc.sim.tables",
    "rewards": "rldc.model.rewards",
    "experiment": "rldc.run.experiment",
    "Simulator": "rldc.sim.simulator:Simulator",
    "Coordinator": "rldc.algos.coordinator:Coordinator",
    "TabularQ": "rldc.learners.tabular:TabularQ",
}


def _resolve(name: str) -> object:
    import importlib

    head, _, rest = name.partition(".")
    if head == "rldc":
        return importlib.import_module(name)
    target = _DOC_NAMESPACES[head]  # an unknown prefix is a table the test no longer understands
    mod, _, attr = target.partition(":")
    obj = importlib.import_module(mod)
    for part in ([attr] if attr else []) + rest.split("."):
        obj = getattr(obj, part)
    return obj


def test_every_function_docs_model_equations_table_names_exists() -> None:
    """The equations table names the function of each equation: each must exist (a renamed or
    deleted function fails here, and so does an equation without a function in the table)."""
    from rldc.model.record import FIELDS

    text = (REPO / "docs" / "model.md").read_text()
    table = text[text.index("## Equations") : text.index("### Leader batteries")]
    rows = [r for r in table.splitlines() if r.startswith("| ") and not r.startswith("| eq.")]
    assert len(rows) >= 20, "the equations table lost its rows"
    named = 0
    for row in rows:
        code = row.rstrip(" |").rsplit(" | ", 1)[-1]
        for tok in re.findall(r"`([^`]+)`", code):
            tok = tok.removesuffix("()")
            if " " in tok or "=" in tok or tok.startswith("np."):
                continue  # a setting, a shape or numpy, not a name of ours
            if "." in tok:
                _resolve(tok)
                named += 1
            elif tok in FIELDS or tok.startswith("mask_"):
                continue
    for eq in ("(1)", "(3)", "(4)", "(5)", "(6)", "(7)", "(8)", "E^ret", "E^effi"):
        row = next(r for r in rows if r.startswith((f"| {eq} ", f"| — | {eq} ")))
        assert "`physics." in row, f"equation {eq} names no physics function"
    assert named >= 30


_SCRIPTS = sorted(
    str(p.relative_to(REPO)) for d in ("scripts", "benchmarks") for p in (REPO / d).glob("*.py")
)


@pytest.mark.parametrize("script", _SCRIPTS)
def test_every_script_imports_and_prints_its_help(script: str) -> None:
    """A module moved or renamed breaks the scripts and benchmarks that import it (none of them
    is imported by the package): each must at least start."""
    import subprocess
    import sys

    r = subprocess.run([sys.executable, str(REPO / script), "--help"], cwd=REPO,
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]


def test_the_build_lists_every_package_and_ships_conf_as_rldc_conf() -> None:
    """pyproject.toml lists the packages by hand (discovery does not follow the package-dir
    mapping of conf/ to rldc.conf): a new package under rldc/ missing there would be left out of
    the wheel."""
    tool = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    on_disk = {
        ".".join(p.parent.relative_to(REPO).parts) for p in (REPO / "rldc").rglob("__init__.py")
    }
    assert set(tool["packages"]) == on_disk | {"rldc.conf"}, set(tool["packages"]) ^ on_disk
    assert (
        tool["package-dir"] == {"rldc.conf": "conf"} and (REPO / "conf" / "__init__.py").is_file()
    )
    assert not (REPO / "rldc" / "conf").exists()  # it would shadow the mapping in a clone


_LONG_SCRIPTS: set[str] = set()  # every script is a thin CLI


def test_scripts_are_thin_command_lines() -> None:
    """The product's entry points parse arguments and call the library (at most 80 lines)."""
    long = {
        p.name: n
        for p in (REPO / "scripts").glob("*.py")
        if p.name not in _LONG_SCRIPTS and (n := len(p.read_text().splitlines())) > 80
    }
    assert not long, f"scripts over 80 lines (move the logic into rldc/analysis/): {long}"


# Functions of rldc/ longer than 80 lines, each with a comment in its body that says why it is
# kept whole ("Longer than 80 lines, kept whole: <why>"). All three are per-slot hot paths whose
# throughput docs/performance.md measures; every other function is split below 80 lines.
_LONG_FUNCTIONS = {
    "rldc/envs/features.py:FeatureEncoder.encode",
    "rldc/learners/tabular.py:TabularQ.update",
    "rldc/sim/motion.py:resolve",
}
_WHY = "# Longer than 80 lines, kept whole:"


def _functions(path) -> list[tuple[str, int, str]]:
    """(qualified name, length in lines, source) of every function in ``path``."""
    import ast

    text = path.read_text()
    lines = text.splitlines()
    out = []

    def walk(node, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.ClassDef):
                walk(child, f"{prefix}{child.name}.")
            elif isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                body = "\n".join(lines[child.lineno - 1 : child.end_lineno])
                out.append((prefix + child.name, child.end_lineno - child.lineno + 1, body))
                walk(child, f"{prefix}{child.name}.")

    walk(ast.parse(text), "")
    return out


def test_no_function_of_the_library_is_over_80_lines_unless_it_says_why() -> None:
    long, unexplained, found = [], [], set()
    for path in sorted((REPO / "rldc").rglob("*.py")):
        rel = path.relative_to(REPO).as_posix()
        for name, n, body in _functions(path):
            if n <= 80:
                continue
            key = f"{rel}:{name}"
            found.add(key)
            if key not in _LONG_FUNCTIONS:
                long.append(f"{key} ({n} lines)")
            elif _WHY not in body:
                unexplained.append(key)
    assert not long, f"functions over 80 lines (split them): {long}"
    assert not unexplained, f"say why these are kept whole ({_WHY!r}): {unexplained}"
    assert found == _LONG_FUNCTIONS, (
        f"no longer over 80 lines, drop them: {_LONG_FUNCTIONS - found}"
    )
