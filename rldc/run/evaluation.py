"""Evaluation and saved runs: the common evaluation episodes, loading a run, evaluating it.

Every evaluation in rldc plays B = 1 simulators on the evaluation seeds
(:func:`rldc.run.seeds.eval_seed`) with every generator of the policy re-seeded per episode
(:func:`rldc.run.seeds.eval_stream_state`), so two policies are compared on the same episodes
with the same tie-break streams.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rldc.algos.coordinator import Coordinator
from rldc.run import checkpoint as ckpt
from rldc.run import seeds
from rldc.run.config import ConfigError, scenario_from_cfg, upgrade, validate
from rldc.run.loop import build, make_trainer, run_episode
from rldc.run.rundir import CHECKPOINT, CONFIG, SUMMARY, resolve_device, run_meta
from rldc.run.stats import ci95
from rldc.run.writers import write_json_atomic
from rldc.sim.simulator import Simulator


def evaluate(
    sim: Simulator,
    coord: Coordinator,
    episodes: int,
    rngs: dict[str, np.random.Generator],
    first: int = 0,
) -> list[float]:
    """Greedy (epsilon = 0, no learning) episodes on the evaluation seeds; their mean E^effi.

    The policy's generators (tie-breaking, fixed rules) are re-seeded per evaluation episode and
    restored afterwards, so evaluation is reproducible and leaves training untouched.
    """
    return [r["ee_mean"] for r in evaluate_episodes(sim, coord, episodes, rngs, first)]


def evaluate_episodes(
    sim: Simulator,
    coord: Coordinator,
    episodes: int,
    rngs: dict[str, np.random.Generator],
    first: int = 0,
    on_record: Callable[[dict[str, np.ndarray]], None] | None = None,
    *,
    learn: bool = False,
) -> list[dict[str, Any]]:
    """:func:`evaluate` (evaluation episodes first .. first+episodes-1) returning each episode's
    :func:`run_episode` result (with the ``record/...`` means). Greedy DQN heads draw nothing
    from their generators at epsilon 0, so every generator of the training run is left as it was
    (tested). ``learn=True`` also hands every slot's rewards to the learners' ``update`` (the
    deviation study's frozen learners record their own rewards there without learning)."""
    saved = {k: r.bit_generator.state for k, r in rngs.items()}
    out = []
    try:
        for i in range(first, first + episodes):
            for j, r in enumerate(rngs.values()):
                r.bit_generator.state = seeds.eval_stream_state(i, j)
            seed = seeds.eval_seed(i)
            out.append(
                run_episode(sim, coord, seed=seed, epsilon=0.0, learn=learn, on_record=on_record)
            )
    finally:
        for k, r in rngs.items():
            r.bit_generator.state = saved[k]
    return out


def eval_name(
    episodes: int,
    first: int = 0,
    env: Mapping[str, Any] | None = None,
    anchor: float | None = None,
) -> str:
    """File name of an evaluation that says what was evaluated (shell- and Hydra-safe):
    ``eval_episodes-5.json``, ``eval_env.K-1000+env.v-30+episodes-10+first-100.json``,
    ``eval_anchor-0.3+episodes-10.json``."""
    from rldc.run.config import safe_name

    parts = [] if anchor is None else [f"anchor-{anchor:g}"]
    parts += [f"env.{k}-{v}" for k, v in sorted((env or {}).items())]
    parts.append(f"episodes-{episodes}")
    if first:
        parts.append(f"first-{first}")
    return "eval_" + safe_name("+".join(parts)) + ".json"


def evaluator(sim: Simulator, coord: Coordinator) -> tuple[Simulator, Coordinator]:
    """A B = 1 simulator of ``sim``'s scenario and ``coord``'s policy acting on it (shared
    learners): evaluation always runs single environments, whatever ``train.batch_envs``."""
    esim = Simulator(sim.sc, batch_size=1, seed=0)
    return esim, coord.on(esim)


def run_config(run_dir: str | Path) -> dict[str, Any]:
    """The validated config a saved run was trained with (``config.json``, else the config in
    ``summary.json``); CheckpointError when the directory holds neither."""
    import json

    run = Path(run_dir)
    if (run / CONFIG).exists():
        return validate(upgrade(json.loads((run / CONFIG).read_text())))
    if (run / SUMMARY).exists():
        data = json.loads((run / SUMMARY).read_text())
        return validate(upgrade(data.get("config", data)))
    raise ckpt.CheckpointError(f"{run} holds no config.json or summary.json")


@dataclass
class LoadedRun:
    """A saved run rebuilt from its directory by :func:`load_run`."""

    path: Path
    config: dict[str, Any]  # the run's validated config, as trained
    sim: Simulator  # the training simulator (B = train.batch_envs) of the (overridden) scenario
    coord: Coordinator  # the policy, with the checkpoint's learners loaded
    rngs: dict[str, np.random.Generator]  # the policy's generators as built (evaluation re-seeds)
    state: dict[str, Any]  # the checkpoint's training state (episode, global_step, ...; or {})

    def evaluator(self) -> tuple[Simulator, Coordinator]:
        """:func:`evaluator` of this run: its B = 1 simulator and policy."""
        return evaluator(self.sim, self.coord)


def load_run(
    run_dir: str | Path,
    *,
    env: Mapping[str, Any] | None = None,
    algo: Mapping[str, str] | None = None,
    device: str | None = None,
    anchor: float | None = None,
) -> LoadedRun:
    """Rebuild a saved run: its config (:func:`run_config`), simulator and coordinator
    (:func:`build`) with the checkpoint's policy loaded (the checkpoint must match the config).

    ``env`` overrides scenario parameters (not ``T`` or ``no_swarm``, fixed by the trained run),
    ``algo`` replaces decisions by fixed rules (e.g. ``{"ft": "greedy"}``: the other learners keep
    their trained state); ``device`` defaults to the run's; ``anchor`` replaces the acting margin
    ``learner.explore.anchor`` (residual acting over the guide rule, 0: off). Raises
    CheckpointError (no checkpoint, no config, or a policy that cannot act on the overridden
    scenario) or ConfigError."""
    run = Path(run_dir)
    if not (run / CHECKPOINT).exists():
        raise ckpt.CheckpointError(f"no checkpoint in {run} (expected {run / CHECKPOINT})")
    c = run_config(run)
    env = dict(env or {})
    for key in env:
        if key not in c["env"]:
            from rldc.run.config import unknown_key_message

            raise ConfigError(unknown_key_message(f"env.{key}"))
        if key in ("T", "no_swarm"):
            raise ConfigError(f"env.{key}: fixed by the trained run, cannot be changed here")
    lr = c["learner"]
    if anchor is not None:
        lr = {**lr, "explore": {**lr["explore"], "anchor": anchor}}
    e = validate(dict(c, env={**c["env"], **env}, algo={**c["algo"], **(algo or {})}, learner=lr))
    _, payload = ckpt.load_checkpoint(run / CHECKPOINT, expect_meta=run_meta(c))
    if anchor is not None and "coordinator" not in payload:
        # a loop learner's policy (expert, mappo, qmix) does not read learner.explore.anchor:
        # the override would be recorded in the result's name and change nothing
        raise ConfigError(
            f"anchor={anchor:g}: only a slot learner's run (learner=dqn or tabular) acts with "
            f"learner.explore.anchor; this run is learner={c['learner'].get('kind')} "
            "(an expert run's margins: scripts/expert_margins.py)"
        )
    dev = resolve_device(c["device"] if device is None else device)
    try:
        if "coordinator" in payload:  # a slot learner's run (rldc.run.loop.EpisodeTrainer)
            sim, coord, rngs = build(e, dev)
            coord.load_state_dict(payload["coordinator"])
        else:  # a loop learner's run: its trainer rebuilds the policy
            trainer = make_trainer(e, dev)
            trainer.load_state_dict(payload)
            sim = Simulator(scenario_from_cfg(e), batch_size=1, seed=0)
            coord, rngs = trainer.policy(sim)
    except (ValueError, KeyError, RuntimeError) as err:
        what = ", ".join(f"env.{k}={v}" for k, v in env.items()) or "this scenario"
        first_line = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ckpt.CheckpointError(
            f"the policy in {run} cannot act with {what}: {first_line}"
        ) from None
    # a trainer without an episode counter (learner=expert: rounds of units) has no "state"
    return LoadedRun(run, c, sim, coord, rngs, payload.get("state", {}))


def evaluate_run(
    run_dir: str | Path,
    episodes: int | None = None,
    *,
    first: int = 0,
    env: Mapping[str, Any] | None = None,
    anchor: float | None = None,
) -> dict[str, Any]:
    """Greedy evaluation of a saved run's policy on evaluation episodes first .. first+episodes-1
    (default: the run's own ``eval.episodes``, from 0), optionally on another scenario (``env``
    overrides, e.g. ``{"K": 1000, "v": 30.0}``) or acting with another
    ``learner.explore.anchor`` margin (``anchor``; residual acting over the guide rule). Writes
    ``<run>/eval_<what>.json`` (see :func:`eval_name`) and returns the result, with its
    ``path``."""
    run = Path(run_dir)
    if not (run / CHECKPOINT).exists():
        raise ckpt.CheckpointError(f"no checkpoint in {run} (expected {run / CHECKPOINT})")
    c = run_config(run)
    n = c["eval"]["episodes"] if episodes is None else episodes
    if not isinstance(n, int) or n < 1:
        raise ConfigError(f"episodes={n!r}: must be an integer >= 1")
    if not isinstance(first, int) or first < 0:
        raise ConfigError(f"first={first!r}: must be an integer >= 0")
    env = dict(env or {})
    loaded = load_run(run, env=env, anchor=anchor)
    values = evaluate(*loaded.evaluator(), n, loaded.rngs, first=first)
    path = run / eval_name(n, first, env, anchor)
    result = {
        "eval_ee_mean": float(np.mean(values)),
        "eval_ee_std": float(np.std(values)),
        "eval_ee_ci95": ci95(values),
        "eval_ee": values,
        "eval_episodes": n,
        "eval_first": first,
        "env_overrides": env,
        "anchor": loaded.coord.anchor,  # the margin the policy acted with
        "checkpoint_episode": loaded.state.get("episode"),  # None: a run without episodes
        "path": str(path),
    }
    write_json_atomic(path, result)
    return result
