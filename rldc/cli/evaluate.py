"""``rldc-eval run=<run dir> [eval.episodes=N] [first=I] [env=<choice>] [env.<key>=<value> ...]``:
greedy evaluation of a saved policy, on the run's scenario or another one, on the evaluation
seeds or others. Arguments follow ``rldc-train``'s override grammar (Hydra's parser: quoting,
typed values) and its key names (``eval.episodes``, ``learner.explore.anchor``, ``env.<key>``,
``env=<choice>``); the short forms ``episodes=`` and ``anchor=`` are the same keys."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Iterable
from dataclasses import fields

from rldc.model.scenario import Scenario
from rldc.run.checkpoint import CheckpointError
from rldc.run.config import MOVED, ConfigError, suggest_key, unknown_key_message
from rldc.run.stats import interval_text

DESCRIPTION = """Greedy evaluation (epsilon = 0, no learning) of the policy saved in a run
directory. Evaluation episode i uses the environment seed SeedSequence([2**31 - 1, i]), the same
for every run (common random numbers); episodes=N first=I evaluates episodes I .. I+N-1. The
result is written beside the run as eval_<what>.json, named after what was evaluated, so
evaluations never overwrite each other."""

EPILOG = """examples:
  rldc-eval run=runs/default/default                            # the run's own eval.episodes
  rldc-eval run=runs/default/default eval.episodes=20 first=100  # 20 other seeds
  rldc-eval run=runs/default/default env.K=1000 env.v=30         # the same policy, another scenario
  rldc-eval run=runs/default/default env=tiny                    # ... a scenario of conf/env/
  rldc-eval run=runs/default/default anchor=0.3                  # anchored acting over greedy
"""

# rldc-train's key -> rldc-eval's short form (both accepted).
ALIASES = {"eval.episodes": "episodes", "learner.explore.anchor": "anchor", "eval.first": "first"}
KEYS = ("run", "episodes", "first", "anchor")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rldc-eval",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "args",
        nargs="*",
        metavar="key=value",
        help="run=<run dir> (required); eval.episodes=N or episodes=N (>= 1, default: the "
        "run's eval.episodes); first=I (>= 0, default 0: the first evaluation episode); "
        "learner.explore.anchor=M or anchor=M (>= 0: act anchored on the greedy heuristic with "
        "margin M; default: the run's; a dqn or tabular run only); env=<choice> (a scenario "
        "of conf/env/); "
        "env.<key>=<value> (any scenario parameter but T and no_swarm)",
    )
    return p


def _number(key: str, text: str, low: int) -> int:
    if not text.lstrip("-").isdigit() or int(text) < low:
        raise ConfigError(f"{key}={text!r}: must be an integer >= {low}")
    return int(text)


def env_overrides(pairs: Iterable[tuple[str, str]], where: str = "env.") -> dict[str, object]:
    """Scenario overrides typed by their :class:`~rldc.model.scenario.Scenario` fields, as
    ``rldc-train``'s schema types ``env.<key>=``: ``[("K", "1000"), ("v", "30")]`` ->
    ``{"K": 1000, "v": 30.0}`` (bools: true/false/1/0). ConfigError (one line, naming
    ``<where><key>``) for an unknown parameter or a value of the wrong type."""
    types = {f.name: getattr(f.type, "__name__", f.type) for f in fields(Scenario)}
    out: dict[str, object] = {}
    for key, raw in pairs:
        key, raw = key.strip(), raw.strip()
        if key not in types:
            hint = suggest_key(f"env.{key}")
            did = f" (did you mean {where}{hint[4:]}?)" if hint and hint.startswith("env.") else ""
            raise ConfigError(f"{where}{key}: unknown scenario parameter{did}")
        kind = types[key]
        try:
            if kind == "bool":
                if raw.lower() not in ("true", "false", "1", "0"):
                    raise ValueError
                out[key] = raw.lower() in ("true", "1")
            elif kind == "int":
                out[key] = int(raw)
            elif kind == "float":
                out[key] = float(raw)
            else:
                out[key] = raw
        except ValueError:
            raise ConfigError(f"{where}{key}={raw!r}: expected a value of type {kind}") from None
    return out


def _margin(text: str) -> float:
    try:
        m = float(text)
    except ValueError:
        m = math.nan
    if not (math.isfinite(m) and m >= 0.0):
        raise ConfigError(f"anchor={text!r}: must be a finite number >= 0 (0: off)")
    return m


def _text(value: object) -> str:
    """A parsed override value back as the text env_overrides and the checks read."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def parse_args(args: list[str]) -> tuple[dict[str, str], list[tuple[str, str]], str | None]:
    """``key=value`` arguments by Hydra's override grammar: (rldc-eval's options, the
    ``env.<key>`` pairs, the ``env=`` choice). ConfigError (one line) for anything else."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parser = OverridesParser.create()
    opts: dict[str, str] = {}
    pairs: list[tuple[str, str]] = []
    choice: str | None = None
    for a in args:
        if "=" not in a:
            raise ConfigError(f"argument {a!r}: expected key=value (see rldc-eval --help)")
        try:
            (o,) = parser.parse_overrides([a])
        except Exception as err:  # noqa: BLE001 - Hydra's grammar errors are of many kinds
            detail = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            raise ConfigError(f"argument {a!r}: {detail}") from None
        key = o.key_or_group
        if o.is_sweep_override():
            raise ConfigError(f"{a}: rldc-eval evaluates one setting (sweep with a shell loop)")
        value = _text(o.value())
        if key == "env":
            choice = value
        elif key.startswith("env."):
            pairs.append((key[4:], value))
        elif ALIASES.get(key, key) in KEYS:
            opts[ALIASES.get(key, key)] = value
        elif MOVED.get(key) in ALIASES:  # learner.anchor: now learner.explore.anchor
            raise ConfigError(unknown_key_message(key))
        else:
            raise ConfigError(
                f"unknown argument {key!r}: use run=, eval.episodes= (episodes=), first=, "
                "learner.explore.anchor= (anchor=), env=<choice> or env.<key>="
            )
    return opts, pairs, choice


def env_choice(choice: str, run: str) -> dict[str, object]:
    """The scenario ``env=<choice>`` selects (conf/env/<choice>.yaml over the scenario's
    defaults) as overrides of the run's own scenario: only the parameters that differ."""
    import json
    from pathlib import Path

    from omegaconf import OmegaConf

    from rldc.cli.train import CONFIG_DIR

    path = Path(CONFIG_DIR) / "env" / f"{choice}.yaml"
    if not path.is_file():
        have = ", ".join(sorted(p.stem for p in path.parent.glob("*.yaml")))
        raise ConfigError(f"env={choice}: no such option (available: {have})")
    node = OmegaConf.to_container(OmegaConf.load(path))
    node.pop("defaults", None)
    full = {f.name: getattr(Scenario(), f.name) for f in fields(Scenario)}
    full.update(env_overrides((k, _text(v)) for k, v in node.items()))
    saved = Path(run) / "config.json"
    if not saved.is_file():
        raise CheckpointError(f"no config.json in {run}: is it an rldc run?")
    own = json.loads(saved.read_text())["env"]
    return {k: v for k, v in full.items() if k not in ("T", "no_swarm") and own.get(k) != v}


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``rldc-eval``; returns the exit status (2 for a bad argument or run)."""
    ns = _parser().parse_args(sys.argv[1:] if argv is None else argv)
    try:
        opts, pairs, choice = parse_args(ns.args)
        if not opts.get("run"):
            raise ConfigError("run=<run dir> is required (see rldc-eval --help)")
        episodes = _number("episodes", opts["episodes"], 1) if "episodes" in opts else None
        first = _number("first", opts["first"], 0) if "first" in opts else 0
        anchor = _margin(opts["anchor"]) if "anchor" in opts else None
        env = env_choice(choice, opts["run"]) if choice else {}
        env.update(env_overrides(pairs))
        from rldc.run.experiment import evaluate_run

        res = evaluate_run(opts["run"], episodes, first=first, env=env, anchor=anchor)
    except (CheckpointError, ConfigError) as err:
        print(f"rldc-eval: {err}", file=sys.stderr)
        return 2
    ee = interval_text(res["eval_ee_mean"], res["eval_ee_ci95"], res["eval_episodes"])
    print(f"eval E^effi {ee} (checkpoint at episode {res['checkpoint_episode']}) -> {res['path']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
