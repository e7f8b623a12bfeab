"""The training system: Algorithm 1's loop over episodes, greedy evaluation, checkpoints, logging.

``train(cfg, out_dir)`` is free of Hydra: it takes a plain (or OmegaConf) config of the schema in
``rldc/config.py`` and a directory, and returns the run summary (also written to summary.json).
"""

from __future__ import annotations

import math
import os
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from rldc import checkpoint as ckpt
from rldc.algos.coordinator import DECISIONS, Coordinator, Decision
from rldc.config import scenario_from_cfg, validate
from rldc.envs.simulator import Simulator
from rldc.logging import Progress, RunLogger, custom_scalars_layout, write_json_atomic
from rldc.metrics import RecordMeans

CHECKPOINT = "checkpoint.pt"
SUMMARY = "summary.json"
EVAL_SEED = (
    2**31 - 1
)  # evaluation episodes use SeedSequence([EVAL_SEED, i]): disjoint from training
# Run settings that may change when a run is resumed or re-evaluated.
RESUMABLE_KEYS = (
    "train.episodes", "train.resume", "train.checkpoint_every", "train.log_every",
    "eval", "name", "progress", "tensorboard", "device", "threads",
)  # fmt: skip
CRASH_ENV = "RLDC_CRASH_AFTER_EPISODE"  # tests: simulate a kill right after this episode


def train_seed(seed: int, episode: int) -> int:
    """Environment seed of training episode ``episode`` of a run with ``seed``."""
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])


def eval_seed(i: int) -> int:
    """Environment seed of evaluation episode i (the same for every run: common random numbers)."""
    return int(np.random.SeedSequence([EVAL_SEED, i]).generate_state(1)[0])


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
    """'auto' -> 'cuda' when available, else 'cpu'."""
    if name != "auto":
        return name
    try:
        import torch

        return "cuda" if torch.cuda.is_available() else "cpu"
    except ImportError:
        return "cpu"


def make_learner_factory(c: dict[str, Any], rng: np.random.Generator, device: str):
    """A factory building one learner per learned decision of the configured kind."""
    lr = c["learner"]
    if lr["kind"] == "tabular":
        from rldc.learners.encoders import STATE_FNS
        from rldc.learners.tabular import TabularLearner

        def tabular(decision: Decision, sim: Simulator):
            return TabularLearner(
                decision.n_agents, decision.n_actions, beta=lr["beta"], sigma=lr["sigma"],
                q_over=lr["q_over"], rng=rng,
            )  # fmt: skip

        tabular.state_fn = STATE_FNS[lr["state"]]  # type: ignore[attr-defined]
        return tabular
    from rldc.learners.deep import make_dqn_factory

    return make_dqn_factory(lr, c["seed"], device)


def build(c: dict[str, Any], device: str = "cpu") -> tuple[Simulator, Coordinator, dict]:
    """Training simulator (B = train.batch_envs) and coordinator of a validated plain config,
    plus the RNGs to checkpoint."""
    sc = scenario_from_cfg(c)
    sim = Simulator(sc, batch_size=c["train"]["batch_envs"], seed=train_seed(c["seed"], 0))
    rngs = {
        "rules": np.random.default_rng([c["seed"], 1]),
        "learners": np.random.default_rng([c["seed"], 2]),
    }
    sources = {d: c["algo"][d] for d in DECISIONS}
    factory = make_learner_factory(c, rngs["learners"], device)
    rewards = {d: c["rewards"][d] for d in DECISIONS}
    coord = Coordinator(
        sim, sources, factory, rng=rngs["rules"], rewards=rewards, state_fn=factory.state_fn
    )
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
) -> dict[str, Any]:
    """Play one episode of T slots in every environment; update the learners when ``learn``.

    ``epsilon``: a rate, or a function of the episode's slot t giving it; ``guide`` likewise the
    probability of heuristic-guided exploration (:meth:`Coordinator.act`). Returns the episode's
    E^effi (time average and Algorithm 1's sum), the mean learner metrics and the ``record/...``
    per-slot means (:mod:`rldc.metrics`)."""
    obs = sim.reset(seed=seed)
    coord.reset()
    T = sim.sc.T
    ee = np.zeros((T, sim.B))
    sums: dict[str, float] = {}
    counts: dict[str, int] = {}
    rec_means = RecordMeans(sim.sc.kappa)
    eps_of = epsilon if callable(epsilon) else (lambda t: epsilon)
    for t in range(T):
        actions, states = coord.act(obs, eps_of(t), guide(t) if guide is not None else 0.0)
        record = sim.step(actions)
        next_obs = sim.observe()
        ee[t] = record["ee"]
        rec_means.add(record)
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
    out["rewards"] = {k: sums[k] / counts[k] for k in sums}
    serving = sim.N + (sim.M if sim.sc.no_swarm else 0)
    out["record"] = rec_means.means(serving)
    return out


def learner_stats(coord: Coordinator, prefix: str) -> dict[str, float]:
    """``<prefix>/<stat>_<decision>`` of every learner offering ``stats()`` (tabular: the share
    of decisions taken in unseen states since the last call)."""
    out: dict[str, float] = {}
    for d, learner in coord.learners.items():
        stats = getattr(learner, "stats", None)
        if stats is not None:
            out.update({f"{prefix}/{k}_{d}": v for k, v in stats().items()})
    return out


def evaluate(
    sim: Simulator, coord: Coordinator, episodes: int, rngs: dict[str, np.random.Generator]
) -> list[float]:
    """Greedy (epsilon = 0, no learning) episodes on the evaluation seeds; their mean E^effi.

    The policy's generators (tie-breaking, fixed rules) are re-seeded per evaluation episode and
    restored afterwards, so evaluation is reproducible and leaves training untouched.
    """
    return [r["ee_mean"] for r in evaluate_episodes(sim, coord, episodes, rngs)]


def evaluate_episodes(
    sim: Simulator, coord: Coordinator, episodes: int, rngs: dict[str, np.random.Generator]
) -> list[dict[str, Any]]:
    """:func:`evaluate` returning each episode's :func:`run_episode` result (with the
    ``record/...`` means). Greedy DQN heads draw nothing from their generators at epsilon 0,
    so every generator of the training run is left as it was (tested)."""
    saved = {k: r.bit_generator.state for k, r in rngs.items()}
    out = []
    try:
        for i in range(episodes):
            for j, r in enumerate(rngs.values()):
                r.bit_generator.state = np.random.default_rng([EVAL_SEED, i, j]).bit_generator.state
            out.append(run_episode(sim, coord, seed=eval_seed(i), epsilon=0.0, learn=False))
    finally:
        for k, r in rngs.items():
            r.bit_generator.state = saved[k]
    return out


def ci95(values: list[float]) -> float:
    """Half-width of a normal-approximation 95% confidence interval of the mean (0 for n < 2)."""
    if len(values) < 2:
        return 0.0
    return float(1.96 * np.std(values, ddof=1) / math.sqrt(len(values)))


def run_meta(c: dict[str, Any]) -> dict[str, Any]:
    """Checkpoint metadata: the fingerprint of the settings a resumed run must share."""
    return {"fingerprint": ckpt.config_fingerprint(c, ignore=RESUMABLE_KEYS)}


def _flat_hparams(c: dict[str, Any]) -> dict[str, Any]:
    keep = {"seed": c["seed"], "algo": c["algo"]["name"], "learner": c["learner"]["kind"]}
    for group in ("env", "algo", "learner", "train", "rewards"):
        for k, v in c[group].items():
            keep[f"{group}.{k}"] = v if isinstance(v, int | float | str | bool) else str(v)
    return keep


LAYOUT = {
    "rldc": {
        "energy efficiency (bit/J)": ["charts/ee_episode", "eval/ee"],
        "rewards": ["rewards/.*"],
        "learners": ["tables/.*", "losses/.*", "q/.*", "grad_norm/.*", "replay/.*"],
        "policy (per slot)": ["record/.*"],
        "executed share": ["executed/.*"],
        "unseen tabular states": ["unseen/.*", "eval_unseen/.*"],
    }
}


def train(cfg: Any, out_dir: str | Path) -> dict[str, Any]:
    """Train (or resume) one run into ``out_dir``; returns and writes the summary."""
    c = validate(cfg)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    device = resolve_device(c["device"])
    import torch

    torch.set_num_threads(c["threads"])
    sim, coord, rngs = build(c, device)
    # Evaluation always runs single environments on the evaluation seeds, whatever train.batch_envs.
    esim = Simulator(sim.sc, batch_size=1, seed=0)
    ecoord = coord.on(esim)
    tr, ev = c["train"], c["eval"]
    write_json_atomic(out / "config.json", c)
    state = {"episode": 0, "global_step": 0, "wall_s": 0.0, "eval_history": []}
    resumed = False
    if tr["resume"]:
        path = Path(tr["resume"]) / CHECKPOINT
        _, payload = ckpt.load_checkpoint(path, expect_meta=run_meta(c))
        coord.load_state_dict(payload["coordinator"])
        for k, r in rngs.items():
            ckpt.set_numpy_rng_state(r, payload["rngs"][k])
        ckpt.set_torch_rng_state(payload["torch_rng"])
        state = payload["state"]
        resumed = True
    # On resume, events and CSV rows after the checkpoint (from the interrupted run) are dropped.
    purge = state["global_step"] + 1 if resumed else None
    logger = RunLogger(out, purge_step=purge, tensorboard=c["tensorboard"])
    if not resumed and c["tensorboard"]:
        custom_scalars_layout(logger, LAYOUT)
    enabled = {"auto": None, "on": True, "off": False}[c["progress"]]
    progress = Progress(tr["episodes"], enabled=enabled, desc="episode", units={"ee": "bit/J"})
    progress.update(state["episode"])
    slots_per_episode = tr["slots"] * tr["batch_envs"]
    last_eval: list[float] = state.get("last_eval", [])
    t_mark = time.perf_counter()  # wall time is accumulated into state["wall_s"] at each save
    crash_after = int(os.environ.get(CRASH_ENV, "-1"))

    def save() -> None:
        nonlocal t_mark
        now = time.perf_counter()
        state["wall_s"] += now - t_mark
        t_mark = now
        state["last_eval"] = last_eval
        payload = {
            "state": state,
            "coordinator": coord.state_dict(),
            "rngs": {k: ckpt.numpy_rng_state(r) for k, r in rngs.items()},
            "torch_rng": ckpt.torch_rng_state(),
        }
        logger.flush()  # everything logged up to the checkpoint is on disk before it
        ckpt.save_checkpoint(out / CHECKPOINT, payload, meta=run_meta(c))

    # The exploration schedule's budget (slots per environment) is the one the run started with:
    # extending a finished run (a larger train.episodes on resume) keeps its schedule.
    total_slots = state.setdefault("budget_slots", tr["episodes"] * tr["slots"])

    def run_eval(step: int, episode: int) -> list[float]:
        """Evaluate, log eval/ee, the greedy policy's record/... means and (tabular) the share
        of its decisions in unseen states; append to the eval history."""
        train_stats = learner_stats(coord, "unseen")  # the training decisions so far
        results = evaluate_episodes(esim, ecoord, ev["episodes"], rngs)
        values = [r["ee_mean"] for r in results]
        scalars = {"eval/ee": float(np.mean(values)), **learner_stats(coord, "eval_unseen")}
        for key in results[0]["record"]:
            scalars[f"eval_{key}"] = float(np.mean([r["record"][key] for r in results]))
        logger.scalars(step, scalars)
        if train_stats and step > 0:
            logger.scalars(step, train_stats)
        wall = state["wall_s"] + (time.perf_counter() - t_mark)
        state["eval_history"].append([episode, float(np.mean(values)), step])
        state.setdefault("eval_wall_s", []).append(wall)  # wall seconds at each evaluation
        return values

    if not resumed and ev["episodes"] > 0 and coord.learners:
        # The untrained policy (zero tables: random tie-breaking) as the curve's starting point.
        run_eval(0, 0)
    try:
        for episode in range(state["episode"], tr["episodes"]):
            first = episode * tr["slots"]
            lr = c["learner"]

            def epsilon(t: int, first: int = first, lr: dict = lr) -> float:
                return epsilon_at(lr, first + t, total_slots)

            def guide(t: int, first: int = first, lr: dict = lr) -> float:
                return guide_at(lr, first + t, total_slots)

            t0 = time.perf_counter()
            res = run_episode(
                sim,
                coord,
                seed=train_seed(c["seed"], episode),
                epsilon=epsilon,
                learn=bool(coord.learners),
                guide=guide,
            )
            dt = time.perf_counter() - t0
            state["episode"] = episode + 1
            state["global_step"] += slots_per_episode
            step = state["global_step"]
            if (episode + 1) % tr["log_every"] == 0 or episode + 1 == tr["episodes"]:
                scalars = {
                    "charts/ee_episode": res["ee_mean"],
                    "charts/ee_sum": res["ee_sum"],
                    "charts/epsilon": epsilon(tr["slots"] - 1),
                    "charts/guide": guide(tr["slots"] - 1),
                    "charts/sps": slots_per_episode / dt,
                    **res["rewards"],
                    **res["record"],
                }
                scalars.update({f"tables/{d}": n for d, n in coord.table_sizes().items()})
                logger.scalars(step, scalars)
            if (episode + 1) % ev["every"] == 0 or episode + 1 == tr["episodes"]:
                if ev["episodes"] > 0:
                    last_eval = run_eval(step, episode + 1)
            progress.update(1, ee=res["ee_mean"])
            every = tr["checkpoint_every"]
            if (every and (episode + 1) % every == 0) or episode + 1 == tr["episodes"]:
                save()
            if episode + 1 == crash_after:
                os._exit(3)
    finally:
        progress.close()
    wall = state["wall_s"] + (time.perf_counter() - t_mark)
    train_slots = state["global_step"]
    summary = {
        "eval_ee_mean": float(np.mean(last_eval)) if last_eval else 0.0,
        "eval_ee_std": float(np.std(last_eval)) if last_eval else 0.0,
        "eval_ee_ci95": ci95(last_eval),
        "eval_ee": [float(x) for x in last_eval],
        "eval_episodes": len(last_eval),
        "eval_history": state["eval_history"],  # [episode, eval E^effi, env-slots]
        "eval_wall_s": state.get("eval_wall_s", []),
        "train_episodes": state["episode"],
        "train_slots": train_slots,
        "wall_s": wall,
        "slots_per_s": train_slots / wall if wall > 0 else 0.0,
        "table_sizes": coord.table_sizes(),
        "algo": c["algo"]["name"],
        "learner": c["learner"]["kind"],
        "seed": c["seed"],
        "config": c,
        "git_revision": git_revision(),
    }
    logger.hparams(_flat_hparams(c), {"hparam/eval_ee": summary["eval_ee_mean"]})
    logger.close()
    write_json_atomic(out / SUMMARY, summary)
    return summary


def evaluate_run(run_dir: str | Path, episodes: int | None = None) -> dict[str, Any]:
    """Greedy evaluation of a saved run's policy; writes eval_summary.json in the run dir."""
    run = Path(run_dir)
    summary_path = run / SUMMARY
    cfg_path = run / "config.json"
    if not (run / CHECKPOINT).exists():
        raise ckpt.CheckpointError(f"no checkpoint in {run} (expected {run / CHECKPOINT})")
    import json

    source = cfg_path if cfg_path.exists() else summary_path
    if not source.exists():
        raise ckpt.CheckpointError(f"{run} holds no config.json or summary.json")
    data = json.loads(source.read_text())
    c = validate(data.get("config", data))
    sim, coord, rngs = build(c, resolve_device(c["device"]))
    sim = Simulator(sim.sc, batch_size=1, seed=0)
    coord = coord.on(sim)
    _, payload = ckpt.load_checkpoint(run / CHECKPOINT, expect_meta=run_meta(c))
    coord.load_state_dict(payload["coordinator"])
    n = c["eval"]["episodes"] if episodes is None else episodes
    values = evaluate(sim, coord, n, rngs)
    result = {
        "eval_ee_mean": float(np.mean(values)) if values else 0.0,
        "eval_ee_std": float(np.std(values)) if values else 0.0,
        "eval_ee_ci95": ci95(values),
        "eval_ee": values,
        "eval_episodes": n,
        "checkpoint_episode": payload["state"]["episode"],
    }
    write_json_atomic(run / "eval_summary.json", result)
    return result
