"""The training system: Algorithm 1's loop over episodes, greedy evaluation, checkpoints, logging.

``train(cfg, out_dir)`` is free of Hydra: it takes a plain (or OmegaConf) config of the schema in
``rldc/config.py`` and a directory, and returns the run summary (also written to summary.json).
"""

from __future__ import annotations

import math
import os
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np

from rldc import checkpoint as ckpt
from rldc.algos.coordinator import DECISIONS, Coordinator, Decision
from rldc.config import scenario_from_cfg, validate
from rldc.envs.simulator import Simulator
from rldc.logging import Progress, RunLogger, custom_scalars_layout, write_json_atomic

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

        tabular.state_fn = STATE_FNS[lr["state"]]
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
    extra = {"state_fn": factory.state_fn} if hasattr(factory, "state_fn") else {}
    coord = Coordinator(
        sim, sources, factory, rng=rngs["rules"], ap_reward=c["rewards"]["ap"],
        td_reward=c["rewards"]["td"], **extra,
    )  # fmt: skip
    return sim, coord, rngs


def epsilon_at(lr: dict[str, Any], episode: int) -> float:
    """Linear schedule from epsilon_start to epsilon over epsilon_decay_episodes."""
    n = lr["epsilon_decay_episodes"]
    if n <= 0:
        return float(lr["epsilon"])
    frac = min(1.0, episode / n)
    return float(lr["epsilon_start"] + frac * (lr["epsilon"] - lr["epsilon_start"]))


def run_episode(
    sim: Simulator, coord: Coordinator, *, seed: int, epsilon: float, learn: bool
) -> dict[str, Any]:
    """Play one episode of T slots in every environment; update the learners when ``learn``."""
    obs = sim.reset(seed=seed)
    coord.reset()
    T = sim.sc.T
    ee = np.zeros((T, sim.B))
    sums: dict[str, float] = {}
    counts: dict[str, int] = {}
    for t in range(T):
        actions, states = coord.act(obs, epsilon)
        record = sim.step(actions)
        next_obs = sim.observe()
        ee[t] = record["ee"]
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
    return out


def evaluate(
    sim: Simulator, coord: Coordinator, episodes: int, rngs: dict[str, np.random.Generator]
) -> list[float]:
    """Greedy (epsilon = 0, no learning) episodes on the evaluation seeds; their mean E^effi.

    The policy's generators (tie-breaking, fixed rules) are re-seeded per evaluation episode and
    restored afterwards, so evaluation is reproducible and leaves training untouched.
    """
    saved = {k: r.bit_generator.state for k, r in rngs.items()}
    values = []
    try:
        for i in range(episodes):
            for j, r in enumerate(rngs.values()):
                r.bit_generator.state = np.random.default_rng([EVAL_SEED, i, j]).bit_generator.state
            res = run_episode(sim, coord, seed=eval_seed(i), epsilon=0.0, learn=False)
            values.append(res["ee_mean"])
    finally:
        for k, r in rngs.items():
            r.bit_generator.state = saved[k]
    return values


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

    if not resumed and ev["episodes"] > 0 and coord.learners:
        # The untrained policy (zero tables: random tie-breaking) as the curve's starting point.
        start = evaluate(esim, ecoord, ev["episodes"], rngs)
        logger.scalars(0, {"eval/ee": float(np.mean(start))})
        state["eval_history"].append([0, float(np.mean(start))])
    try:
        for episode in range(state["episode"], tr["episodes"]):
            epsilon = epsilon_at(c["learner"], episode)
            t0 = time.perf_counter()
            res = run_episode(
                sim,
                coord,
                seed=train_seed(c["seed"], episode),
                epsilon=epsilon,
                learn=bool(coord.learners),
            )
            dt = time.perf_counter() - t0
            state["episode"] = episode + 1
            state["global_step"] += slots_per_episode
            step = state["global_step"]
            if (episode + 1) % tr["log_every"] == 0 or episode + 1 == tr["episodes"]:
                scalars = {
                    "charts/ee_episode": res["ee_mean"],
                    "charts/ee_sum": res["ee_sum"],
                    "charts/epsilon": epsilon,
                    "charts/sps": slots_per_episode / dt,
                    **res["rewards"],
                }
                sizes = coord.table_sizes()
                if c["learner"]["kind"] == "tabular":
                    scalars.update({f"tables/{d}": n for d, n in sizes.items()})
                elif sizes:
                    scalars["charts/replay_size"] = sum(sizes.values())
                logger.scalars(step, scalars)
            if (episode + 1) % ev["every"] == 0 or episode + 1 == tr["episodes"]:
                if ev["episodes"] > 0:
                    last_eval = evaluate(esim, ecoord, ev["episodes"], rngs)
                    logger.scalars(step, {"eval/ee": float(np.mean(last_eval))})
                    state["eval_history"].append([episode + 1, float(np.mean(last_eval))])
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
        "eval_history": state["eval_history"],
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
