"""The training system: Algorithm 1's loop over episodes, greedy evaluation, checkpoints, logging.

``train(cfg, out_dir)`` is free of Hydra: it takes a plain (or OmegaConf) config of the schema in
``rldc/run/config.py`` and a directory, and returns the run summary (also written to summary.json).
"""

from __future__ import annotations

import errno
import glob
import os
import shutil
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rldc.algos.coordinator import Coordinator
from rldc.algos.rollout import RolloutPlanner
from rldc.learners.config import learner_config
from rldc.model.decisions import DECISIONS
from rldc.run import checkpoint as ckpt
from rldc.run import metrics as M
from rldc.run import seeds
from rldc.run.config import ConfigError, complete, scenario_from_cfg, validate
from rldc.run.metrics import RecordMeans
from rldc.run.progress import Progress
from rldc.run.stats import ci95
from rldc.run.writers import RunLogger, custom_scalars_layout, write_json_atomic
from rldc.sim.simulator import Simulator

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
             "events.out.tfevents.*", "eval_*.json", "replay*")  # fmt: skip


class RunError(RuntimeError):
    """A run cannot start, resume or continue (one line, naming the directory and the fix)."""


class Interrupted(RuntimeError):
    """Training stopped on SIGINT/SIGTERM after checkpointing; ``exit_code`` is 128 + signal."""

    def __init__(self, signum: int, episode: int, out: Path) -> None:
        self.signum, self.episode, self.out = signum, episode, out
        self.exit_code = 128 + signum
        name = signal.Signals(signum).name
        super().__init__(f"{name}: stopped after episode {episode}, checkpoint in {out}")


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
        diff = config_diff(saved, c) if saved is not None else []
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
    """The code's git revision (with '-dirty' when the tree has changes), or 'unknown'."""
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=here, capture_output=True, text=True, timeout=5,
        ).stdout.strip()  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (rev + ("-dirty" if dirty else "")) if rev else "unknown"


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


def make_learner_factory(c: dict[str, Any], rng: np.random.Generator, device: str):
    """The learner factory of a config's ``learner`` (built by its settings dataclass, with the
    states it reads as ``.state_fn``); ``rng`` is the learners' generator."""
    return learner_config(c["learner"]).make(
        rng=rng, seed_of=lambda name: seeds.decision_seed(c["seed"], name), device=device
    )


def build(c: dict[str, Any], device: str = "cpu") -> tuple[Simulator, Coordinator, dict]:
    """Training simulator (B = train.batch_envs) and coordinator of a validated plain config,
    plus the RNGs to checkpoint."""
    sc = scenario_from_cfg(c)
    sim = Simulator(sc, batch_size=c["train"]["batch_envs"], seed=seeds.train_seed(c["seed"], 0))
    rngs = {"rules": seeds.rules_rng(c["seed"]), "learners": seeds.learners_rng(c["seed"])}
    sources = {d: c["algo"][d] for d in DECISIONS}
    factory = make_learner_factory(c, rngs["learners"], device)
    rewards = {d: c["rewards"][d] for d in DECISIONS}
    coord = Coordinator(
        sim, sources, factory, rng=rngs["rules"], rewards=rewards, state_fn=factory.state_fn,
        anchor=float(c["learner"].get("anchor", 0.0)),
    )  # fmt: skip
    pl = c["algo"].get("plan") or {}
    if pl.get("decisions"):  # algo=rollout: the rules' joint action improved by rollouts
        coord.planner = RolloutPlanner(
            sim, coord, pl["horizon"], pl["mc"], seed=pl["seed"],
            decisions=tuple(pl["decisions"]), popularity=pl["popularity"],
            positions=pl.get("positions", "exact"),
        )  # fmt: skip
    return sim, coord, rngs


def epsilon_at(lr: dict[str, Any], slot: int, total_slots: int) -> float:
    """Linear schedule from epsilon_start to epsilon over the first ``epsilon_decay`` fraction of
    the training budget (``slot`` of ``total_slots``, counted per environment), then constant."""
    span = lr["epsilon_decay"] * total_slots
    if span <= 0:
        return float(lr["epsilon"])
    frac = min(1.0, slot / span)
    return float(lr["epsilon_start"] + frac * (lr["epsilon"] - lr["epsilon_start"]))


def guide_at(lr: dict[str, Any], slot: int, total_slots: int) -> float:
    """Heuristic-guided exploration: ``learner.guide`` decaying linearly to 0 over the same
    first ``epsilon_decay`` fraction of the budget as epsilon (0 when there is no decay)."""
    g = float(lr.get("guide", 0.0))
    span = lr["epsilon_decay"] * total_slots
    if g <= 0.0 or span <= 0:
        return 0.0
    return g * max(0.0, 1.0 - slot / span)


def run_episode(
    sim: Simulator,
    coord: Coordinator,
    *,
    seed: int,
    epsilon: float | Callable[[int], float],
    learn: bool,
    guide: Callable[[int], float] | None = None,
    on_record: Callable[[dict[str, np.ndarray]], None] | None = None,
) -> dict[str, Any]:
    """Play one episode of T slots in every environment; update the learners when ``learn``.

    ``epsilon``: a rate, or a function of the episode's slot t giving it; ``guide`` likewise the
    probability of heuristic-guided exploration (:meth:`Coordinator.act`). Returns the episode's
    E^effi (time average and Algorithm 1's sum), under ``rewards`` the episode means of what the
    coordinator reports per decision (rewards, executed shares, learner metrics) by tag, and the
    ``record/...`` per-slot means (:mod:`rldc.run.metrics`). ``on_record`` is called with every
    slot record."""
    obs = sim.reset(seed=seed)
    coord.reset()
    T = sim.sc.T
    ee = np.zeros((T, sim.B))
    sums: dict[tuple[str, str], float] = {}
    counts: dict[tuple[str, str], int] = {}
    rec_means = RecordMeans(sim.sc.kappa)
    eps_of = epsilon if callable(epsilon) else (lambda t: epsilon)
    for t in range(T):
        actions, states = coord.act(obs, eps_of(t), guide(t) if guide is not None else 0.0)
        record = sim.step(actions)
        next_obs = sim.observe()
        ee[t] = record["ee"]
        rec_means.add(record)
        if on_record is not None:
            on_record(record)
        if learn:
            metrics = coord.update(obs, states, actions, record, next_obs, done=t == T - 1)
            for k, v in metrics.items():
                sums[k] = sums.get(k, 0.0) + v
                counts[k] = counts.get(k, 0) + 1
        obs = next_obs
    out: dict[str, Any] = {
        "ee_mean": float(ee.mean()),  # time-average E^effi (P1), averaged over the B envs
        "ee_sum": float(ee.sum(axis=0).mean()),  # Algorithm 1's per-episode sum
    }
    out["rewards"] = M.decision_scalars({k: sums[k] / counts[k] for k in sums})
    serving = sim.sc.n_serving
    out["record"] = rec_means.means(serving)
    return out


def learner_stats(coord: Coordinator, prefix: str) -> dict[str, float]:
    """``<prefix>/<stat>_<decision>`` (:func:`rldc.run.metrics.stats_tag`) of every learner
    offering ``stats()`` (tabular: the share of decisions taken in unseen states since the last
    call)."""
    out: dict[str, float] = {}
    for d, learner in coord.learners.items():
        stats = getattr(learner, "stats", None)
        if stats is not None:
            out.update({M.stats_tag(prefix, k, d): v for k, v in stats().items()})
    return out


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


def run_meta(c: dict[str, Any]) -> dict[str, Any]:
    """Checkpoint metadata: the fingerprint of the settings a resumed run must share."""
    return {"fingerprint": ckpt.config_fingerprint(c, ignore=RESUMABLE_KEYS)}


def _flat_hparams(c: dict[str, Any]) -> dict[str, Any]:
    keep = {"seed": c["seed"], "algo": c["algo"]["name"], "learner": c["learner"]["kind"]}
    for group in ("env", "algo", "learner", "train", "rewards"):
        for k, v in c[group].items():
            keep[f"{group}.{k}"] = v if isinstance(v, int | float | str | bool) else str(v)
    return keep


class _StopSignals:
    """SIGINT/SIGTERM set a flag (the loop checkpoints after the current episode and stops); a
    second SIGINT stops at once. Only installed in the main thread; restored on exit."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict[int, Any] = {}

    def install(self) -> _StopSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        if self.signum is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.signum = signum
        import logging

        logging.getLogger("rldc").warning(
            "%s: checkpointing after this episode (Ctrl-C again to stop at once, keeping the "
            "last checkpoint)",
            signal.Signals(signum).name,
        )

    def restore(self) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()


class _Training:
    """One run's training: its objects, counters and files (``train`` drives it).

    ``state`` is what a checkpoint holds besides the coordinator and the generators: episode,
    global_step (env-slots so far), wall_s, eval_history, eval_wall_s, last_eval, budget_slots.
    """

    def __init__(self, c: dict[str, Any], out: Path, payload: dict | None, device: str) -> None:
        import torch

        self.c, self.out = c, out
        self.tr, self.ev = c["train"], c["eval"]
        torch.set_num_threads(c["threads"])
        self.sim, self.coord, self.rngs = build(c, device)
        self.esim, self.ecoord = evaluator(self.sim, self.coord)  # single envs, evaluation seeds
        write_json_atomic(out / CONFIG, c)
        self.state: dict[str, Any] = {"episode": 0, "global_step": 0, "wall_s": 0.0,
                                      "eval_history": []}  # fmt: skip
        self.resumed = payload is not None
        if payload is not None:
            self.coord.load_state_dict(payload["coordinator"])
            for k, r in self.rngs.items():
                ckpt.set_numpy_rng_state(r, payload["rngs"][k])
            ckpt.set_torch_rng_state(payload["torch_rng"])
            self.state = payload["state"]
        # On resume, events and CSV rows after the checkpoint (from the interrupted run) go.
        purge = self.state["global_step"] + 1 if self.resumed else None
        self.logger = RunLogger(out, purge_step=purge, tensorboard=c["tensorboard"])
        if not self.resumed and c["tensorboard"]:
            custom_scalars_layout(self.logger, M.LAYOUT)
        enabled = {"auto": None, "on": True, "off": False}[c["progress"]]
        self.progress = Progress(
            self.tr["episodes"], enabled=enabled, desc="episode", units={"ee": "bit/J"}
        )
        self.progress.update(self.state["episode"])
        self.slots_per_episode = self.tr["slots"] * self.tr["batch_envs"]
        self.last_eval: list[float] = self.state.get("last_eval", [])
        self.t_mark = time.perf_counter()  # wall time goes into state["wall_s"] at each save
        self.saved_episode = self.state["episode"] if self.resumed else None
        # The exploration schedule's budget (slots per environment) is the one the run started
        # with: extending a finished run (a larger train.episodes on resume) keeps its schedule.
        self.total_slots = self.state.setdefault(
            "budget_slots", self.tr["episodes"] * self.tr["slots"]
        )

    def wall(self) -> float:
        """Training wall seconds so far (over every session of the run)."""
        return self.state["wall_s"] + (time.perf_counter() - self.t_mark)

    def save(self) -> None:
        """Checkpoint (after flushing the logs); RunError naming what is intact on OSError."""
        now = time.perf_counter()
        self.state["wall_s"] += now - self.t_mark
        self.t_mark = now
        self.state["last_eval"] = self.last_eval
        payload = {
            "state": self.state,
            "coordinator": self.coord.state_dict(),
            "rngs": {k: ckpt.numpy_rng_state(r) for k, r in self.rngs.items()},
            "torch_rng": ckpt.torch_rng_state(),
        }
        try:
            self.logger.flush()  # everything logged up to the checkpoint is on disk before it
            meta = {**run_meta(self.c), "config": self.c}
            ckpt.save_checkpoint(self.out / CHECKPOINT, payload, meta=meta)
        except OSError as err:
            kept = (
                f"the last checkpoint (episode {self.saved_episode}) is intact; free space and "
                f"continue with: {resume_command(self.out)}"
                if self.saved_episode is not None
                else "no checkpoint was written yet"
            )
            raise RunError(f"{os_error_line(err)}; {kept}") from err
        self.saved_episode = self.state["episode"]

    def evaluate(self, step: int, episode: int) -> list[float]:
        """Evaluate, log eval/ee, the greedy policy's record/... means and (tabular) the share
        of its decisions in unseen states; append to the eval history."""
        coord = self.coord
        train_stats = learner_stats(coord, M.UNSEEN)  # the training decisions so far
        results = evaluate_episodes(self.esim, self.ecoord, self.ev["episodes"], self.rngs)
        values = [r["ee_mean"] for r in results]
        scalars = {M.EVAL_EE: float(np.mean(values)), **learner_stats(coord, M.EVAL + M.UNSEEN)}
        for key in results[0]["record"]:
            scalars[M.EVAL + key] = float(np.mean([r["record"][key] for r in results]))
        self.logger.scalars(step, scalars)
        if train_stats and step > 0:
            self.logger.scalars(step, train_stats)
        self.state["eval_history"].append([episode, float(np.mean(values)), step])
        self.state.setdefault("eval_wall_s", []).append(self.wall())  # wall s at each evaluation
        return values

    def episode(self, episode: int) -> dict[str, Any]:
        """Play and learn one training episode (B environments); log its scalars."""
        tr, lr, total = self.tr, self.c["learner"], self.total_slots
        first = episode * tr["slots"]

        def epsilon(t: int) -> float:
            return epsilon_at(lr, first + t, total)

        def guide(t: int) -> float:
            return guide_at(lr, first + t, total)

        t0 = time.perf_counter()
        seed = seeds.train_seed(self.c["seed"], episode)
        learn = bool(self.coord.learners)
        res = run_episode(
            self.sim, self.coord, seed=seed, epsilon=epsilon, learn=learn, guide=guide
        )
        dt = time.perf_counter() - t0
        self.state["episode"] = episode + 1
        self.state["global_step"] += self.slots_per_episode
        if (episode + 1) % tr["log_every"] == 0 or episode + 1 == tr["episodes"]:
            scalars = {
                M.EE_EPISODE: res["ee_mean"],
                M.EE_SUM: res["ee_sum"],
                M.EPSILON: epsilon(tr["slots"] - 1),
                M.GUIDE: guide(tr["slots"] - 1),
                M.SPS: self.slots_per_episode / dt,
                **res["rewards"],
                **res["record"],
            }
            sizes = self.coord.table_sizes()
            scalars.update({M.decision_tag("table_size", d): n for d, n in sizes.items()})
            scalars.update({M.decision_tag("plan", d): n / self.slots_per_episode
                            for d, n in self.coord.plan_changes.items()})  # fmt: skip
            self.logger.scalars(self.state["global_step"], scalars)
        return res

    def summary(self) -> dict[str, Any]:
        """The run's summary.json (the final evaluation, the history, the budget, the config)."""
        c, state, last = self.c, self.state, self.last_eval
        wall, train_slots = self.wall(), state["global_step"]
        return {
            "eval_ee_mean": float(np.mean(last)) if last else 0.0,
            "eval_ee_std": float(np.std(last)) if last else 0.0,
            "eval_ee_ci95": ci95(last),
            "eval_ee": [float(x) for x in last],
            "eval_episodes": len(last),
            "eval_history": state["eval_history"],  # [episode, eval E^effi, env-slots]
            "eval_wall_s": state.get("eval_wall_s", []),
            "train_episodes": state["episode"],
            "train_slots": train_slots,
            "wall_s": wall,
            "slots_per_s": train_slots / wall if wall > 0 else 0.0,
            "table_sizes": self.coord.table_sizes(),
            "algo": c["algo"]["name"],
            "learner": c["learner"]["kind"],
            "seed": c["seed"],
            "config": c,
            "git_revision": git_revision(),
        }


def train(cfg: Any, out_dir: str | Path) -> dict[str, Any]:
    """Train (or resume) one run into ``out_dir``; returns and writes the summary.

    ``cfg`` may be partial (a mapping or :class:`rldc.run.config.Config`): missing keys take the
    schema defaults. Everything is checked before anything is written: a bad value raises
    ConfigError, a refused resume or an existing run in ``out_dir`` (without
    ``train.overwrite``) RunError. SIGINT/SIGTERM checkpoint after the current episode and raise
    :class:`Interrupted`.
    """
    c = validate(complete(cfg))
    out = Path(out_dir)
    tr, ev = c["train"], c["eval"]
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
    run = _Training(c, out, payload, device)
    if not run.resumed and ev["episodes"] > 0 and run.coord.learners:
        run.evaluate(0, 0)  # the untrained policy (random tie-breaking): the curve's start
    stop = _StopSignals().install()
    try:
        for episode in range(run.state["episode"], tr["episodes"]):
            res = run.episode(episode)
            done = episode + 1
            if (done % ev["every"] == 0 or done == tr["episodes"]) and ev["episodes"] > 0:
                run.last_eval = run.evaluate(run.state["global_step"], done)
            run.progress.update(1, ee=res["ee_mean"])
            every = tr["checkpoint_every"]
            if (every and done % every == 0) or done == tr["episodes"]:
                run.save()
            if stop.signum is not None and done < tr["episodes"]:
                if run.saved_episode != done:
                    run.save()
                raise Interrupted(stop.signum, done, out)
    except BaseException:
        run.logger.close()
        raise
    finally:
        stop.restore()
        run.progress.close()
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
        return validate(json.loads((run / CONFIG).read_text()))
    if (run / SUMMARY).exists():
        data = json.loads((run / SUMMARY).read_text())
        return validate(data.get("config", data))
    raise ckpt.CheckpointError(f"{run} holds no config.json or summary.json")


@dataclass
class LoadedRun:
    """A saved run rebuilt from its directory by :func:`load_run`."""

    path: Path
    config: dict[str, Any]  # the run's validated config, as trained
    sim: Simulator  # the training simulator (B = train.batch_envs) of the (overridden) scenario
    coord: Coordinator  # the policy, with the checkpoint's learners loaded
    rngs: dict[str, np.random.Generator]  # the policy's generators as built (evaluation re-seeds)
    state: dict[str, Any]  # the checkpoint's training state (episode, global_step, ...)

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
    ``learner.anchor`` (residual acting over the guide rule, 0: off). Raises CheckpointError (no
    checkpoint, no config, or a policy that cannot act on the overridden scenario) or
    ConfigError."""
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
    lr = c["learner"] if anchor is None else {**c["learner"], "anchor": anchor}
    e = validate(dict(c, env={**c["env"], **env}, algo={**c["algo"], **(algo or {})}, learner=lr))
    _, payload = ckpt.load_checkpoint(run / CHECKPOINT, expect_meta=run_meta(c))
    sim, coord, rngs = build(e, resolve_device(c["device"] if device is None else device))
    try:
        coord.load_state_dict(payload["coordinator"])
    except (ValueError, KeyError, RuntimeError) as err:
        what = ", ".join(f"env.{k}={v}" for k, v in env.items()) or "this scenario"
        first_line = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ckpt.CheckpointError(
            f"the policy in {run} cannot act with {what}: {first_line}"
        ) from None
    return LoadedRun(run, c, sim, coord, rngs, payload["state"])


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
    overrides, e.g. ``{"K": 1000, "v": 30.0}``) or acting with another ``learner.anchor``
    margin (``anchor``; residual acting over the guide rule). Writes ``<run>/eval_<what>.json`` (see
    :func:`eval_name`) and returns the result, with its ``path``."""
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
        "checkpoint_episode": loaded.state["episode"],
        "path": str(path),
    }
    write_json_atomic(path, result)
    return result
