"""Hydra entry point: ``rldc-train`` / ``python -m rldc.cli.train`` (see README for examples).

Everything a run needs is checked before Hydra writes anything (``.hydra/``, the log file): the
config composes and validates (every job of a sweep), a resume matches the run it continues, the
output directory is writable and holds no other run. Each failure is one line on stderr, exit 2.
"""

from __future__ import annotations

import copy
import json
import logging
import os
import re
import shlex
import shutil
import string
import sys
import textwrap
import time
import traceback
from importlib.resources import files
from pathlib import Path
from typing import Any, NoReturn

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, ListConfig, OmegaConf, open_dict

from rldc.run.config import ConfigError, register_configs, safe_name, unknown_key_message

CONFIG_DIR = str(files("rldc.conf"))  # conf/ in a clone, rldc/conf/ in the wheel
JOB_NAME = "train"  # Hydra's job name (the log file is <run dir>/train.log)
FAILED = "failed.txt"  # one line in a sweep job directory whose job failed
log = logging.getLogger("rldc")


def _dirname(override_dirname: str) -> str:
    """Run sub-directory from the overrides ('default' when there are none): no '=' or ','."""
    return safe_name(override_dirname or "default")


def usable_cpus() -> int:
    """The cores this process may run on: its CPU affinity, capped by a cgroup (v2) CPU quota
    where one is set (a container's quota is not visible to ``os.cpu_count``)."""
    n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    try:
        quota, period = Path("/sys/fs/cgroup/cpu.max").read_text().split()[:2]
        if quota != "max":
            n = min(n, max(1, int(quota) // int(period)))
    except (OSError, ValueError):
        pass
    return max(1, n)


def _jobs(threads: Any = 1) -> int:
    """Parallel sweep jobs that keep every core busy without oversubscribing it: the usable
    cores divided by the torch threads of each job (``threads``), at least 1."""
    return max(1, usable_cpus() // max(1, int(threads)))


def install() -> None:
    """Register the config schemas, the greedy heuristic's rules (``algo/greedy_rules``) and the
    resolvers of the configs (idempotent): ``rldc_dirname`` (run folder names) and
    ``rldc_jobs`` (the local launcher's n_jobs)."""
    from hydra.core.config_store import ConfigStore

    from rldc.algos.coordinator import GUIDE_RULES

    register_configs()
    # The greedy heuristic's rules, defined once (GUIDE_RULES): algo=greedy, distilled and
    # rollout select this node in their defaults lists instead of restating the rules.
    ConfigStore.instance().store(group="algo", name="greedy_rules", node=dict(GUIDE_RULES))
    if not OmegaConf.has_resolver("rldc_dirname"):
        OmegaConf.register_new_resolver("rldc_dirname", _dirname)
    if not OmegaConf.has_resolver("rldc_jobs"):
        OmegaConf.register_new_resolver("rldc_jobs", _jobs)


install()


# --------------------------------------------------------------------------------------------
# composition and pre-flight checks (nothing is written here)


def _composition_line(err: Exception) -> str:
    """One line for a Hydra composition error; unknown keys get the closest valid key."""
    text = str(err)
    cause = err.__cause__ or err.__context__
    key = getattr(cause, "full_key", None)
    if cause is not None and type(cause).__name__ in ("ConfigKeyError", "ConfigAttributeError"):
        m = re.search(r"Could not override '([^']+)'", text)
        return unknown_key_message(m.group(1) if m else str(key))
    m = re.search(r"(?:Error merging override\s+|Could not override ')([^' ]+)", text)
    if cause is not None and m:
        detail = str(cause).strip().splitlines()[0]
        return f"{m.group(1)}: {detail}"
    m = re.search(r"Could not find '([^']+)'", text)
    if m:
        group, _, choice = m.group(1).rpartition("/")
        opts = re.findall(r"^\t(\S+)$", text, flags=re.M)
        hide = ("_schema", "_rules")  # ConfigStore nodes the yamls select, not choices
        avail = f" (available: {', '.join(o for o in opts if not o.endswith(hide))})"
        return f"{group or choice}={choice}: no such option" + (avail if opts else "")
    m = re.search(r"Key '([^']+)' (?:is )?not in", text)
    if m:
        return unknown_key_message(m.group(1))
    return text.strip().splitlines()[0] if text.strip() else type(err).__name__


def compose_config(overrides: list[str]) -> DictConfig:
    """The config ``rldc-train <overrides>`` would run (with its ``hydra`` node); ConfigError."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3", job_name=JOB_NAME):
            return compose("config", overrides=list(overrides), return_hydra_config=True)
    except Exception as err:  # noqa: BLE001 - Hydra and OmegaConf raise many kinds
        raise ConfigError(_composition_line(err)) from None
    finally:
        GlobalHydra.instance().clear()


def _plain(cfg: DictConfig) -> dict[str, Any]:
    if "hydra" in cfg:
        cfg = copy.copy(cfg)
        with open_dict(cfg):
            del cfg["hydra"]
    return OmegaConf.to_container(cfg, resolve=True)


def _explicit_keys(overrides: list[str]) -> list[str] | None:
    """Dotted keys that the command line sets (a group override sets its whole group);
    None: a preset (``experiment=``) sets everything."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    keys = []
    for o in OverridesParser.create().parse_overrides(overrides):
        key = o.key_or_group
        if key.startswith("hydra") or key in ("train.resume",):
            continue
        if key == "experiment":
            return None
        keys.append(key.replace("/", "."))
    return keys


def _get(tree: dict, dotted: str) -> Any:
    for part in dotted.split("."):
        tree = tree[part]
    return tree


def _set(tree: dict, dotted: str, value: Any) -> None:
    *head, last = dotted.split(".")
    for part in head:
        tree = tree.setdefault(part, {})
    tree[last] = copy.deepcopy(value)


def saved_config(run: Path) -> dict[str, Any]:
    """The config a run was trained with (config.json, else summary.json); RunError otherwise."""
    from rldc.run.experiment import CONFIG, SUMMARY, RunError

    if not run.is_dir():
        raise RunError(f"cannot resume {run}: no such directory")
    from rldc.run.config import upgrade

    if (run / CONFIG).exists():
        return upgrade(json.loads((run / CONFIG).read_text()))
    if (run / SUMMARY).exists():
        return upgrade(json.loads((run / SUMMARY).read_text())["config"])
    raise RunError(f"cannot resume {run}: it is not an rldc run (no {CONFIG})")


def resume_config(composed: dict[str, Any], overrides: list[str], run: Path) -> dict[str, Any]:
    """The run's saved config with only what the command line sets explicitly taken from it."""
    saved = saved_config(run)
    keys = _explicit_keys(overrides)
    c = copy.deepcopy(composed) if keys is None else copy.deepcopy(saved)
    for key in keys or ():
        try:
            _set(c, key, _get(composed, key))
        except (KeyError, TypeError):
            continue
    if keys is not None:  # env.T and env.no_swarm follow train.slots and algo unless set
        if "env.T" not in keys:
            c["env"]["T"] = c["train"]["slots"]
        if "env.no_swarm" not in keys:
            c["env"]["no_swarm"] = c["algo"]["no_swarm"]
    c["train"]["resume"] = str(run)
    c["train"]["overwrite"] = False
    return c


def _hydra_files(out: Path) -> list[Path]:
    return [out / ".hydra", out / f"{JOB_NAME}.log"]


def _quote(value: str) -> str:
    """A Hydra override value that parses back to ``value`` whatever its characters."""
    return "'" + value.replace("\\", "\\\\").replace("'", "\\'") + "'"


def preflight_run(overrides: list[str]) -> list[str]:
    """Check a single run; returns extra Hydra overrides. Raises ConfigError/RunError."""
    from rldc.run.config import complete, validate
    from rldc.run.experiment import RunError, check_resume, check_writable, is_run, resolve_device

    cfg = compose_config(overrides)
    composed = _plain(cfg)
    resume = composed["train"].get("resume")
    if resume:
        run = Path(resume)
        c = validate(complete(resume_config(composed, overrides, run)))
        resolve_device(c["device"])
        check_resume(run, c)
        check_writable(run)
        # Hydra logs into the run it continues and leaves the run's own .hydra/ as it was.
        return [f"hydra.run.dir={_quote(str(run))}", "hydra.output_subdir=null"]
    c = validate(complete(composed))
    resolve_device(c["device"])
    out = Path(str(cfg.hydra.run.dir))
    if is_run(out) and not c["train"]["overwrite"]:
        raise RunError(
            f"{out} already holds a run: continue it with train.resume={out}, or start afresh "
            "with train.overwrite=true"
        )
    check_writable(out)
    if c["train"]["overwrite"]:
        for p in _hydra_files(out):
            if p.is_dir():
                shutil.rmtree(p)
            elif p.exists():
                p.unlink()
    return []


def sweep_jobs(overrides: list[str]) -> tuple[list[list[str]], DictConfig]:
    """The job override lists of ``rldc-train -m <overrides>`` (the basic sweeper's expansion,
    the preset's ``hydra.sweeper.params`` first) and the base config."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parser = OverridesParser.create()
    try:
        parsed = parser.parse_overrides(overrides)
    except Exception as err:  # noqa: BLE001
        raise ConfigError(_composition_line(err)) from None
    base = compose_config([o.input_line for o in parsed if not o.is_sweep_override()])
    params = OmegaConf.select(base, "hydra.sweeper.params") or {}
    merged = parser.parse_overrides([f"{k}={v}" for k, v in params.items()] + list(overrides))
    batches = BasicSweeper.split_arguments(merged, None)
    return [job for batch in batches for job in batch], base


def check_launcher(base: DictConfig) -> None:
    """A Slurm launcher needs Slurm's commands on this machine: ConfigError (one line) without
    them, instead of submitit's traceback at the first submission."""
    target = str(OmegaConf.select(base, "hydra.launcher._target_") or "")
    if not target.endswith("SlurmLauncher"):
        return
    missing = [cmd for cmd in ("sbatch", "srun") if shutil.which(cmd) is None]
    if missing:
        raise ConfigError(
            f"hydra/launcher=slurm needs Slurm's {' and '.join(missing)} on PATH (not found): "
            "run the sweep on a Slurm login node, or here with hydra/launcher=local"
        )


def preflight_sweep(overrides: list[str]) -> tuple[Path, list[list[str]]]:
    """Validate every job of a sweep before any starts: one line per bad value (ConfigError).
    Returns the sweep directory and the jobs' override lists."""
    from rldc.run.config import complete, validate
    from rldc.run.experiment import resolve_device

    jobs, base = sweep_jobs(overrides)
    check_launcher(base)
    problems: dict[str, list[int]] = {}
    for i, job in enumerate(jobs):
        try:
            c = validate(complete(_plain(compose_config(job))))
            resolve_device(c["device"])
        except ConfigError as err:
            problems.setdefault(str(err), []).append(i)
    if problems:
        lines = [
            f"{msg} (job{'s' if len(ids) > 1 else ''} {', '.join(map(str, ids))})"
            for msg, ids in problems.items()
        ]
        raise ConfigError(
            f"{len(problems)} bad value(s) in the sweep, no job started:\n" + "\n".join(lines)
        )
    return Path(str(base.hydra.sweep.dir)), jobs


# --------------------------------------------------------------------------------------------
# the Hydra task


def _shown(path: Path) -> str:
    """``path`` relative to the working directory when it lies below it (as a user types it)."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def _sweep_job(cfg: DictConfig, out: Path, task_overrides: list[str]) -> float | None:
    """One sweep job: skipped when finished, resumed when a checkpoint is there, else fresh; a
    failure is logged and written to ``failed.txt`` without stopping the other jobs."""
    from rldc.learners.config import learner_config
    from rldc.learners.deep import DQNConfig
    from rldc.run.config import complete, validate
    from rldc.run.experiment import CHECKPOINT, SUMMARY, run_meta, train

    (out / FAILED).unlink(missing_ok=True)
    try:
        c = validate(complete(_plain(cfg)))
        explicit = _explicit_keys(task_overrides) or []
        dqn = isinstance(learner_config(c["learner"]), DQNConfig)  # dqn and what builds on it
        if dqn and "learner.checkpoint_replay" not in explicit:
            c["learner"]["checkpoint_replay"] = False  # lean checkpoints by default in sweeps
        fp = run_meta(c)["fingerprint"]
        if not c["train"]["overwrite"] and (out / SUMMARY).exists():
            done = json.loads((out / SUMMARY).read_text())
            same = run_meta(done["config"])["fingerprint"] == fp
            if same and done["train_episodes"] >= c["train"]["episodes"]:
                log.info("%s: finished earlier, skipped", _shown(out))
                return done["eval_ee_mean"]
        if not c["train"]["overwrite"] and (out / CHECKPOINT).exists():
            c["train"]["resume"] = str(out)
            log.info("%s: resuming", _shown(out))
        else:
            c["train"]["overwrite"] = True  # leftovers of a job that never checkpointed
        summary = train(c, out)
    except Exception as err:  # noqa: BLE001 - a failed job must not stop the sweep
        line = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        log.error("job %s failed: %s\n%s", _shown(out), line, traceback.format_exc())
        try:
            (out / FAILED).write_text(line + "\n")
        except OSError:
            pass
        return None
    return summary["eval_ee_mean"]


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="config")
def _task(cfg: DictConfig) -> float | None:
    """Train one run (or one sweep job) in Hydra's run or job directory."""
    from hydra.types import RunMode

    from rldc.learners.base import TrainerError
    from rldc.run.checkpoint import CheckpointError
    from rldc.run.experiment import (
        Interrupted,
        RunError,
        eval_command,
        os_error_line,
        resume_command,
        train,
    )
    from rldc.run.stats import interval_text

    hc = HydraConfig.get()
    out = Path(hc.runtime.output_dir)
    task_overrides = list(hc.overrides.task)
    if hc.mode == RunMode.MULTIRUN:
        try:
            return _sweep_job(cfg, out, task_overrides)
        except Interrupted as err:
            print(f"rldc-train: {err}; re-run the same sweep command to continue", file=sys.stderr)
            sys.exit(err.exit_code)
    try:
        if cfg.train.resume:
            out = Path(cfg.train.resume)
            c = resume_config(_plain(cfg), task_overrides, out)
        else:
            c = cfg
        summary = train(c, out)
    except Interrupted as err:
        print(f"rldc-train: {err}; continue with: {resume_command(_shown(out))}", file=sys.stderr)
        sys.exit(err.exit_code)
    except KeyboardInterrupt:
        print(
            f"rldc-train: interrupted; the last checkpoint is kept, continue with: "
            f"{resume_command(_shown(out))}",
            file=sys.stderr,
        )
        sys.exit(130)
    except (ConfigError, RunError, CheckpointError) as err:
        _refuse(err)
    except OSError as err:
        print(f"rldc-train: {os_error_line(err)}", file=sys.stderr)
        sys.exit(1)
    except TrainerError as err:
        print(f"rldc-train: {err}", file=sys.stderr)
        sys.exit(1)
    ee = interval_text(summary["eval_ee_mean"], summary["eval_ee_ci95"], summary["eval_episodes"])
    budgets = summary.get("train_budgets", [])
    extended = (
        f" (budget extended: {' -> '.join(map(str, budgets))} {summary['train_unit']}s)"
        if len(budgets) > 1
        else ""
    )
    log.info(
        "%s: eval E^effi %s; %d slots in %.1f s%s -> %s",
        summary["algo"], ee, summary["train_slots"], summary["wall_s"], extended, _shown(out),
    )  # fmt: skip
    log.info("continue: %s | evaluate: %s", resume_command(_shown(out)), eval_command(_shown(out)))
    return summary["eval_ee_mean"]


def _refuse(err: Exception) -> NoReturn:
    """A bad config or a run that cannot start: one line on stderr, exit status 2."""
    kind = "config error: " if isinstance(err, ConfigError) else ""
    print(f"rldc-train: {kind}{err}", file=sys.stderr)
    sys.exit(2)


def _report_sweep(sweep_dir: Path, n_jobs: int, since: float) -> int:
    """List the jobs of this sweep that failed (their ``failed.txt``); the exit status."""
    failed = sorted(
        p for p in sweep_dir.glob(f"*/{FAILED}") if p.stat().st_mtime >= since - 1
    ) if sweep_dir.is_dir() else []  # fmt: skip
    if not failed:
        return 0
    print(f"rldc-train: {len(failed)} of {n_jobs} sweep jobs failed:", file=sys.stderr)
    for p in failed:
        print(f"  {_shown(p.parent)}: {p.read_text().strip()}", file=sys.stderr)
    print("re-run the same command to retry them (finished jobs are skipped)", file=sys.stderr)
    return 1


def help_text() -> str:
    """The page of ``rldc-train --help``: the Hydra help template ``hydra/help/rldc.yaml`` of the
    config folder, its ``$APP_CONFIG_GROUPS`` listed from the group folders (nothing composed,
    no torch imported: it prints in well under a second)."""
    conf = Path(CONFIG_DIR)
    node = OmegaConf.create({"hydra": {"help": OmegaConf.load(conf / "hydra/help/rldc.yaml")}})
    template = str(OmegaConf.to_container(node, resolve=True)["hydra"]["help"]["template"])
    return string.Template(template).safe_substitute(APP_CONFIG_GROUPS=_groups_text(conf))


def _groups_text(conf: Path) -> str:
    """``  env          paper*, capacity_bound, ...`` per group, in the defaults list's order."""
    defaults: dict[str, str] = {}
    for item in OmegaConf.to_container(OmegaConf.load(conf / "config.yaml")).get("defaults", []):
        if isinstance(item, dict):
            for key, value in item.items():
                defaults[key.split()[-1]] = str(value)
    groups = sorted(
        {p.parent.relative_to(conf).as_posix() for p in conf.rglob("*.yaml") if p.parent != conf}
        - {"hydra/help"}
    )
    groups.sort(key=lambda g: list(defaults).index(g) if g in defaults else len(defaults))
    lines = []
    for group in groups:
        names = sorted(p.stem for p in (conf / group).glob("*.yaml"))
        names.sort(key=lambda n: n != defaults.get(group))
        shown = ", ".join(n + ("*" if n == defaults.get(group) else "") for n in names)
        lines.append(
            textwrap.fill(shown, 98, initial_indent=f"  {group:<16}", subsequent_indent=" " * 18)
        )
    return "\n".join(lines)


def _option(args: list[str], *names: str) -> str | None:
    """The value of ``--name VALUE`` / ``--name=VALUE`` among Hydra's flags, else None."""
    for k, a in enumerate(args):
        for name in names:
            if a == name and k + 1 < len(args):
                return args[k + 1]
            if a.startswith(name + "="):
                return a.split("=", 1)[1]
    return None


def print_sweep_configs(args: list[str]) -> None:
    """``rldc-train -m --cfg job|hydra|all [--resolve] [-p PKG] <overrides>``: each job's config,
    headed by its overrides (Hydra prints configs for single runs only)."""
    kind = _option(args, "--cfg", "-c") or "job"
    package = _option(args, "--package", "-p")
    skip = {"-m", "--multirun", "--resolve", "--cfg", "-c", "--package", "-p", kind, package}
    overrides = [a for a in args if a not in skip and not a.startswith(("--cfg=", "--package="))]
    jobs, _ = sweep_jobs(overrides)
    for i, job in enumerate(jobs):
        cfg = compose_config(job)
        if kind == "job":
            cfg = OmegaConf.create(_plain(cfg)) if "--resolve" in args else _unresolved(cfg)
        elif kind == "hydra":
            cfg = OmegaConf.create({"hydra": cfg.hydra})
        node = OmegaConf.select(cfg, package) if package else cfg
        if isinstance(node, DictConfig | ListConfig):
            text = OmegaConf.to_yaml(node, resolve="--resolve" in args)
        else:
            text = f"{package}: {node}\n"
        print(f"# job {i}: {shlex.join(job) or '(no overrides)'}\n{text}")


def _unresolved(cfg: DictConfig) -> DictConfig:
    out = copy.copy(cfg)
    with open_dict(out):
        del out["hydra"]
    return out


def main(argv: list[str] | None = None) -> None:
    """``rldc-train [-m] [overrides]``: pre-flight checks, then the Hydra app."""
    args = list(sys.argv[1:] if argv is None else argv)
    if "-h" in args or "--help" in args:
        print(help_text())
        return
    from rldc.run.checkpoint import CheckpointError
    from rldc.run.experiment import RunError
    from rldc.run.provenance import record_command

    prog = sys.argv[0] if sys.argv else "rldc-train"
    record_command(["rldc-train", *args])
    multirun = any(a in ("-m", "--multirun") for a in args)
    passthrough = any(a.startswith("-") and a not in ("-m", "--multirun") for a in args)
    overrides = [a for a in args if a not in ("-m", "--multirun")]
    sweep: tuple[Path, list[list[str]]] | None = None
    extra: list[str] = []
    try:
        if multirun and passthrough and _option(args, "--cfg", "-c"):
            print_sweep_configs(args)
            return
        if not passthrough:  # --info, --cfg, --hydra-help, ...: Hydra's own
            if multirun:
                sweep = preflight_sweep(overrides)
            else:
                extra = preflight_run(overrides)
    except (ConfigError, RunError, CheckpointError) as err:
        _refuse(err)
    sys.argv = [prog, *args, *extra]
    t0 = time.time()
    _task()
    if sweep is not None:
        from rldc.run.callbacks import write_sweep_table

        print(write_sweep_table(sweep[0], sweep[1]))
        code = _report_sweep(sweep[0], len(sweep[1]), t0)
        if code:
            sys.exit(code)


if __name__ == "__main__":
    main()
