"""The run system's entry point: ``train(cfg, out_dir)`` drives one run of any learner.

``train`` is free of Hydra: it takes a plain (or OmegaConf) config of the schema in
``rldc/run/config.py`` and a directory, and returns the run summary (also written to
summary.json). The learner's :class:`rldc.learners.base.Trainer` does the work unit by unit
(:class:`rldc.run.loop.EpisodeTrainer` for the slot learners); this module owns what every run
shares: the directory checks (:mod:`rldc.run.rundir`), the logger, the progress bar, checkpoints
between units, signals (:mod:`rldc.run.signals`) and the summary.

The names of the rooms below are re-exported here, so ``from rldc.run.experiment import ...``
keeps working for every public function of the run system.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from rldc.learners.base import Policy, Trainer
from rldc.run import checkpoint as ckpt
from rldc.run import metrics as M
from rldc.run.config import complete, scenario_from_cfg, validate
from rldc.run.evaluation import (
    LoadedRun,
    eval_name,
    evaluate,
    evaluate_episodes,
    evaluate_run,
    evaluator,
    load_run,
    run_config,
)
from rldc.run.loop import (
    EpisodeTrainer,
    build,
    learner_stats,
    make_learner_factory,
    make_trainer,
    run_episode,
)
from rldc.run.progress import Progress
from rldc.run.provenance import provenance
from rldc.run.rundir import (
    CHECKPOINT,
    CONFIG,
    RESUMABLE_KEYS,
    RUN_FILES,
    SUMMARY,
    RunError,
    check_resume,
    check_writable,
    clear_run,
    config_diff,
    eval_command,
    flatten,
    git_revision,
    is_run,
    os_error_line,
    resolve_device,
    resume_command,
    run_meta,
)
from rldc.run.signals import Interrupted, StopSignals
from rldc.run.stats import ci95
from rldc.run.writers import RunLogger, custom_scalars_layout, write_json_atomic
from rldc.sim.simulator import Simulator

__all__ = [
    "CHECKPOINT", "CONFIG", "RESUMABLE_KEYS", "RUN_FILES", "SUMMARY", "EpisodeTrainer",
    "Interrupted", "LoadedRun", "RunError", "build", "check_resume", "check_writable",
    "clear_run", "config_diff", "eval_command", "eval_name", "evaluate",
    "evaluate_episodes", "evaluate_run", "evaluator", "flatten", "git_revision",
    "is_run", "learner_stats", "load_run", "make_learner_factory", "make_trainer",
    "os_error_line", "resolve_device", "resume_command", "run_config", "run_episode", "run_meta",
    "train",
]  # fmt: skip


def _flat_hparams(c: dict[str, Any]) -> dict[str, Any]:
    keep = {"seed": c["seed"], "algo": c["algo"]["name"], "learner": c["learner"]["kind"]}
    for group in ("env", "algo", "learner", "train", "rewards"):
        items = dict(c[group])
        if group == "learner":  # the exploration settings, one hparam each
            items.update(flatten(items.pop("explore", {}), "explore."))
        for k, v in items.items():
            keep[f"{group}.{k}"] = v if isinstance(v, int | float | str | bool) else str(v)
    return keep


class _Context:
    """The :class:`rldc.learners.base.RunContext` a run lends its trainer."""

    def __init__(self, c: dict[str, Any], out: Path, device: str, logger: RunLogger,
                 stop: StopSignals, wall_s: float) -> None:  # fmt: skip
        self.config, self.out, self.device = c, out, device
        self.logger, self._stop = logger, stop
        self.eval_sim = Simulator(scenario_from_cfg(c), batch_size=1, seed=0)
        self.ci95 = ci95
        self._wall0, self._t0 = wall_s, time.perf_counter()

    @property
    def stop_requested(self) -> bool:
        return self._stop.signum is not None

    def log(self, step: int, scalars: Mapping[str, float]) -> None:
        self.logger.scalars(step, scalars)

    def evaluate(
        self, policy: Policy, rngs: Mapping[str, np.random.Generator], episodes: int | None = None,
        first: int = 0,
    ) -> list[dict[str, Any]]:  # fmt: skip
        n = self.config["eval"]["episodes"] if episodes is None else episodes
        sim = policy.sim  # type: ignore[attr-defined]
        return evaluate_episodes(sim, policy, n, dict(rngs), first)  # type: ignore[arg-type]

    def wall(self) -> float:
        return self._wall0 + (time.perf_counter() - self._t0)


def _budgets(payload: dict | None, c: dict[str, Any], total: int) -> list[int]:
    """The budgets a run has been given (units of its trainer), the current one last: a resume
    with a larger ``train.episodes`` adds one."""
    budgets = [int(b) for b in (payload or {}).get("train_budgets", [])]
    if payload is not None and not budgets:  # a checkpoint from before train_budgets
        first = payload.get("state", {}).get("budget_slots")  # the episode loop's first budget
        if first:
            budgets = [int(first) // c["train"]["slots"]]
    if not budgets or budgets[-1] != total:
        budgets.append(int(total))
    return budgets


class _Run:
    """One run's files around its trainer: logger, progress, checkpoints, the summary."""

    def __init__(self, c: dict[str, Any], out: Path, payload: dict | None, device: str) -> None:
        self.c, self.out = c, out
        self.trainer: Trainer = make_trainer(c, device)
        write_json_atomic(out / CONFIG, c)
        self.resumed = payload is not None
        wall = 0.0
        if payload is not None:
            self.trainer.load_state_dict(payload)
            wall = float(payload.get("run_wall_s", payload.get("state", {}).get("wall_s", 0.0)))
        # On resume, events and CSV rows after the checkpoint (from the interrupted run) go.
        purge = self.trainer.global_step + 1 if self.resumed else None
        self.logger = RunLogger(out, purge_step=purge, tensorboard=c["tensorboard"])
        if not self.resumed and c["tensorboard"]:
            custom_scalars_layout(self.logger, M.LAYOUT)
        self.stop = StopSignals()
        self.ctx = _Context(c, out, device, self.logger, self.stop, wall)
        enabled = {"auto": None, "on": True, "off": False}[c["progress"]]
        t = self.trainer
        self.progress = Progress(t.total, enabled=enabled, desc=t.unit, units={"ee": "bit/J"})
        self.progress.update(t.done)
        self.saved = t.done if self.resumed else None
        self.budgets = _budgets(payload, c, t.total)

    def save(self) -> None:
        """Checkpoint (after flushing the logs); RunError naming what is intact on OSError."""
        payload = self.trainer.state_dict()
        payload["run_wall_s"] = self.ctx.wall()
        payload["train_budgets"] = self.budgets
        try:
            self.logger.flush()  # everything logged up to the checkpoint is on disk before it
            meta = {**run_meta(self.c), "config": self.c}
            ckpt.save_checkpoint(self.out / CHECKPOINT, payload, meta=meta)
        except OSError as err:
            unit = self.trainer.unit
            kept = (
                f"the last checkpoint ({unit} {self.saved}) is intact; free space and "
                f"continue with: {resume_command(self.out)}"
                if self.saved is not None
                else "no checkpoint was written yet"
            )
            raise RunError(f"{os_error_line(err)}; {kept}") from err
        self.saved = self.trainer.done

    def loop(self) -> None:
        """Units until the budget is spent; checkpoint when due and at the end; stop on a
        signal after checkpointing."""
        t = self.trainer
        t.start(self.ctx, self.resumed)
        self.stop.install()
        try:
            while t.done < t.total:
                shown = t.step(self.ctx)
                self.progress.update(1, **shown)
                finished = t.done >= t.total
                if finished or t.checkpoint_due():
                    self.save()
                if self.stop.signum is not None and not finished:
                    if self.saved != t.done:
                        self.save()
                    raise Interrupted(self.stop.signum, t.done, self.out, t.unit)
        except BaseException:
            self.logger.close()
            raise
        finally:
            self.stop.restore()
            self.progress.close()

    def summary(self) -> dict[str, Any]:
        """summary.json: the final evaluation, the trainer's history and budgets (``train_budgets``:
        each budget the run was given, in ``train_unit``s, the first one first), the config and
        where it came from (version, revision, command)."""
        c, wall = self.c, self.ctx.wall()
        own = self.trainer.summary(self.ctx)
        last = own.get("eval_ee", [])
        slots = own.get("train_slots", self.trainer.global_step)
        origin = provenance()
        return {
            "eval_ee_mean": float(np.mean(last)) if last else 0.0,
            "eval_ee_std": float(np.std(last)) if last else 0.0,
            "eval_ee_ci95": ci95(last),
            "eval_episodes": len(last),
            **own,
            "wall_s": wall,
            "slots_per_s": slots / wall if wall > 0 else 0.0,
            "algo": c["algo"]["name"],
            "learner": c["learner"]["kind"],
            "seed": c["seed"],
            "train_budgets": self.budgets,
            "train_unit": self.trainer.unit,
            "config": c,
            "version": origin["version"],
            "revision": origin["git_revision"],
            "command": origin["command"],
            "git_revision": origin["git_revision"] or "unknown",  # the older key, kept
        }


def train(cfg: Any, out_dir: str | Path) -> dict[str, Any]:
    """Train (or resume) one run into ``out_dir``; returns and writes the summary.

    ``cfg`` may be partial (a mapping or :class:`rldc.run.config.Config`): missing keys take the
    schema defaults. Everything is checked before anything is written: a bad value raises
    ConfigError, a refused resume or an existing run in ``out_dir`` (without
    ``train.overwrite``) RunError. SIGINT/SIGTERM checkpoint after the current unit of work (an
    episode for the slot learners) and raise :class:`Interrupted`.
    """
    c = validate(complete(cfg))
    out = Path(out_dir)
    tr = c["train"]
    device = resolve_device(c["device"])
    payload = None
    if tr["resume"]:
        _, payload = check_resume(tr["resume"], c)
    elif is_run(out) and not tr["overwrite"]:
        raise RunError(
            f"{out} already holds a run: continue it with train.resume={out}, or start afresh "
            "with train.overwrite=true"
        )
    check_writable(out)
    if not tr["resume"] and tr["overwrite"]:
        clear_run(out)
    out.mkdir(parents=True, exist_ok=True)
    run = _Run(c, out, payload, device)
    run.loop()
    summary = run.summary()
    try:
        run.logger.hparams(_flat_hparams(c), {M.HPARAM_EVAL_EE: summary["eval_ee_mean"]})
        run.logger.close()
        write_json_atomic(out / SUMMARY, summary)
    except OSError as err:
        raise RunError(
            f"{os_error_line(err)}; the final checkpoint is intact: free space and write the "
            f"summary with: {resume_command(out)}"
        ) from err
    return summary
