"""Approximate policy iteration with rollouts: distil the rollout planner into per-type networks.

    python scripts/rollout_distil.py [k=v ...] --seed 0 [--episodes 40] [--horizon 8] [--mc 4]
        [--margins 0 25 50 100 200] [--out runs/distil/s0]

(scenario overrides ``k=v`` go first or after a one-value option: ``--margins``, ``--plan``,
``--pool`` and ``--with`` take every value that follows them.)

1. Collect. ``--episodes`` training episodes (environment seeds ``rldc.run.seeds.train_seed``,
   disjoint from the evaluation episodes) are played by the rollout improvement of the greedy
   heuristic (:class:`rldc.algos.rollout.RolloutPlanner`). At every slot the planner's paired
   gain of every valid action of every LT, DC, FT and TD agent over greedy's action (bit/J summed
   over the horizon) is stored with the agent's DQN features (``rldc.envs.features``; followers
   see the greedy leaders' planned moves, as the gains assume them).
2. Fit. One network per decision, shared by that decision's agents (the DQN heads' layout),
   regresses the gains of the valid actions (masked mean squared error; greedy's own action has
   gain 0): a learned advantage over the heuristic, A(s, a) = Q^greedy(s, a) - Q^greedy(s, greedy).
3. Act and evaluate. The learned policy is anchored acting over greedy (``learner.anchor``): an
   agent keeps greedy's action unless the best valid action's predicted gain exceeds greedy's by
   more than the margin (bit/J over the horizon). The margin is chosen on validation episodes
   (evaluation episodes 100-109), then the policy and greedy are evaluated on the common
   evaluation episodes 0-9 (``rldc.run.experiment.evaluate``: seeds and tie-break streams of every
   evaluation in rldc). No rollouts are made when acting.

The heads read the DQN features and, with ``--rule`` (the default), the rule block
(:func:`rule_block`: greedy's action one-hot, and for FT how many other followers aim at the same
cell), since the gains are relative to greedy's action. Re-running with the same ``--out`` reuses
the collected ``data.npz`` (a new fit and evaluation, no new collection).

``--workers W`` collects in W processes (contiguous blocks of episodes; the data are the same
for any W: the played greedy's tie-breaks are one stream per episode,
``rldc.run.seeds.collect_rules_rng``; runs collected before this option used one stream per
run, so their data differ from a re-run in those tie-breaks only). ``--evaluate FIRST N --with
RUN ...`` evaluates ``--out``'s heads joined by other runs' heads of other decisions (say an LT
run's and an FT run's together).

Writes ``data.npz`` (the collected features and gains), ``heads.pt`` and ``result.json`` to
``--out`` and prints the numbers. This is a model-based learner: the collection uses the
simulator as a model (copies of the current state with re-drawn futures), which the model-free
learners of rldc do not.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np
import torch

from rldc.algos.advantage import rule_block
from rldc.algos.coordinator import GUIDE_RULES, Coordinator
from rldc.algos.rollout import DECIDED, RolloutPlanner
from rldc.analysis.stats import mean_ci
from rldc.cli.evaluate import env_overrides
from rldc.envs.features import EncoderCache, FeatureEncoder
from rldc.learners.distilled import AdvantageHead, load_heads, member_seed
from rldc.model.scenario import Scenario
from rldc.run import seeds
from rldc.run.experiment import evaluate
from rldc.sim.plan import leader_next_cell, with_plan
from rldc.sim.simulator import Simulator

COLS = ("x", "r", "g", "s", "m", "a")  # features, rule block, gains, their SEs, mask, greedy
VALIDATION_FIRST = 100  # evaluation episodes 100.. choose the margin; 0..9 report


def collect(
    sc: Scenario, seed: int, episodes: int, horizon: int, mc: int, log: bool = True,
    plan: tuple[str, ...] = DECIDED, label_slots: int | None = None, workers: int = 1,
) -> dict[str, dict[str, np.ndarray]]:  # fmt: skip
    """Features, gains, masks and greedy actions of every agent-slot of the decisions in
    ``plan`` (module step 1); the planner changes only those (the others follow greedy).
    ``label_slots`` = k: greedy plays every episode and only k of its slots, drawn uniformly
    without replacement (``default_rng([seed, e, 5107])``), are labelled; the episode stops after
    the last of them. Many short labelled stretches of many layouts instead of whole episodes of
    few: the devices are static within an episode, so an episode's slots share one layout.
    ``workers`` > 1: contiguous blocks of episodes are collected by that many processes and
    joined in episode order; every random stream is per episode (environment, tie-breaks, the
    labelled slots) or per slot (the planner's futures), so the data are the same for any
    ``workers``."""
    if workers < 1:
        raise ValueError(f"workers={workers!r}: must be >= 1")
    blocks = [b for b in np.array_split(np.arange(episodes), workers) if b.size]
    args = [(sc, seed, b.tolist(), horizon, mc, log, tuple(plan), label_slots) for b in blocks]
    if len(blocks) == 1:
        parts = [_collect_episodes(*args[0])]
    else:
        with _spawn_pool(len(blocks)) as pool:
            parts = pool.starmap(_collect_episodes, args)
    return {d: {k: np.concatenate([p[d][k] for p in parts]) for k in COLS} for d in plan}


def _spawn_pool(n: int) -> mp.pool.Pool:
    """A pool of n spawned processes. Spawn, not fork: a fork of a process with threads
    (torch's) can deadlock in the child. Spawned workers import this script by name, so its
    folder must be on the path."""
    here = str(Path(__file__).resolve().parent)
    if here not in sys.path:
        sys.path.insert(0, here)
    return mp.get_context("spawn").Pool(n)


def label_picks(seed: int, e: int, T: int, k: int) -> np.ndarray:
    """The k slots of training episode ``e`` that a ``--label-slots k`` collection labels
    (uniform without replacement, ``default_rng([seed, e, 5107])``), sorted."""
    return np.sort(np.random.default_rng([seed, e, 5107]).choice(T, k, False))


def played_slots(seed: int, episodes: int, T: int, k: int | None) -> int:
    """Environment-slots greedy plays in collecting episodes 0..episodes-1: T each, or with
    ``--label-slots k`` up to the last labelled slot (the episode stops there)."""
    if k is None:
        return episodes * T
    return int(sum(label_picks(seed, e, T, k)[-1] + 1 for e in range(episodes)))


def _collect_episodes(
    sc: Scenario, seed: int, episodes: list[int], horizon: int, mc: int, log: bool,
    plan: tuple[str, ...], label_slots: int | None,
) -> dict[str, dict[str, np.ndarray]]:  # fmt: skip
    """:func:`collect` of the training episodes ``episodes`` in one process."""
    torch.set_num_threads(1)
    sim = Simulator(sc, batch_size=1, seed=0)
    greedy = Coordinator(sim, dict(GUIDE_RULES), None, rng=seeds.collect_rules_rng(seed, 0))
    planner = RolloutPlanner(sim, greedy, horizon, mc, seed=seed, decisions=plan)
    enc = FeatureEncoder(sim)
    side = sim.Gc if sc.flat else sc.G
    data: dict[str, dict[str, list]] = {d: {k: [] for k in COLS} for d in plan}
    t_start = time.perf_counter()
    for n_done, e in enumerate(episodes, 1):
        t0 = time.perf_counter()
        obs = sim.reset(seed=seeds.train_seed(seed, e))
        greedy.reset()
        greedy.rng = seeds.collect_rules_rng(seed, e)
        if label_slots is None:
            picks, last = None, sc.T - 1
        else:
            picks = set(label_picks(seed, e, sc.T, label_slots).tolist())
            last = max(picks)
        for t in range(last + 1):
            base, _ = greedy.act(obs, 0.0)
            if picks is not None and t not in picks:
                sim.step(base)
                obs = sim.observe()
                continue
            pobs = with_plan(obs, leader_next_cell(obs, base["er"], base["lt"], side))
            feats = {**enc(obs, "leader"), **enc(pobs, "follower")}
            if picks is None:
                actions, _, g = planner.improve(sim, obs, base)
            else:
                actions, g = base, planner.gains(sim, obs, base)
            for d in plan:
                data[d]["x"].append(feats[d][0])
                data[d]["r"].append(rule_block(sim, obs if d == "lt" else pobs, d)[0])
                data[d]["g"].append(np.nan_to_num(g.mean[d], nan=0.0).astype(np.float32))
                data[d]["s"].append(np.nan_to_num(g.se[d], nan=0.0).astype(np.float32))
                data[d]["m"].append(obs[f"mask_{d}"][0])
                data[d]["a"].append(g.base[d])
            sim.step(actions)
            obs = sim.observe()
        if log and picks is None:  # whole episodes: each one's time
            print(f"collect episode {e}: {time.perf_counter() - t0:.0f} s", flush=True)
        elif log and n_done % 100 == 0:  # labelled slots: the time so far, every 100 episodes
            print(f"collect episode {e} ({n_done} of {len(episodes)} here): "
                  f"{time.perf_counter() - t_start:.0f} s", flush=True)  # fmt: skip
    return {d: {k: np.stack(v) for k, v in cols.items()} for d, cols in data.items()}


def fit_head(
    x: np.ndarray, g: np.ndarray, m: np.ndarray, hidden: int, seed: int, fit_seed: int,
    epochs: int, rule: bool, members: int = 1, floor: float | None = None,
    weight: np.ndarray | None = None, workers: int = 1,
) -> tuple[AdvantageHead, tuple[float, float]]:  # fmt: skip
    """One decision's head of ``members`` networks (weights from ``seed``, shuffles from
    ``fit_seed``) fitted on the agent-rows ``x``, ``g``, ``m``; with ``workers`` > 1 the members
    are fitted in that many processes and joined (the same head as one process fits). Returns
    the head and its (train, held-out) MSE."""
    if workers > 1 and members > 1:
        jobs = [(x, g, m, hidden, member_seed(seed, k), member_seed(fit_seed, k), epochs, rule, 1,
                 floor, weight) for k in range(members)]  # fmt: skip
        with _spawn_pool(min(workers, members)) as pool:
            parts = pool.starmap(fit_head, jobs)
        head = AdvantageHead.join([h for h, _ in parts])
        return head, head.mse(x, g, m, floor)
    head = AdvantageHead(x.shape[1], g.shape[1], hidden, seed=seed, rule=rule, members=members)
    return head, head.fit(x, g, m, epochs, seed=fit_seed, floor=floor, weight=weight)


def policy(
    sim: Simulator, heads: dict[str, AdvantageHead], margin: float, seed: int, rule: bool = True
) -> Coordinator:
    """Anchored acting over greedy with the learned advantages (margin 0: their argmax);
    ``rule``: the heads read the rule block (:func:`rule_block`) after the features."""
    encoder = EncoderCache()

    def state_fn(obs, s, role=None):
        out = encoder(s)(obs, role)
        if rule:
            out = {d: np.concatenate([x, rule_block(s, obs, d)], axis=-1) if d in heads else x
                   for d, x in out.items()}  # fmt: skip
        return out

    sources = {**GUIDE_RULES, **dict.fromkeys(heads, "learn")}  # the rest: greedy's rules
    return Coordinator(
        sim, sources, lambda d, s: heads[d.name], rng=seeds.rules_rng(seed),
        state_fn=state_fn, anchor=margin,
    )  # fmt: skip


def greedy(sim: Simulator, seed: int) -> Coordinator:
    """The greedy heuristic (``algo=greedy``) with a run's rules generator."""
    return Coordinator(sim, dict(GUIDE_RULES), None, rng=seeds.rules_rng(seed))


def scores(sc: Scenario, coord: Coordinator, first: int, n: int) -> list[float]:
    """E^effi of evaluation episodes first..first+n-1 (the evaluation seeds and streams)."""
    sim = Simulator(sc, batch_size=1, seed=0)
    return evaluate(sim, coord.on(sim), n, {"rules": coord.rng}, first)


def choose_and_test(
    sc: Scenario, heads: dict[str, AdvantageHead], margins: list[float], seed: int, n: int,
    rule: bool = True,
) -> dict:  # fmt: skip
    """The margin with the best mean on the validation episodes, then the reported episodes
    0..n-1 at that margin (and, for transparency, at every margin) and greedy on both sets."""
    sim = Simulator(sc, batch_size=1, seed=0)

    def mean(first: int, m: float | None) -> float:
        c = greedy(sim, seed) if m is None else policy(sim, heads, m, seed, rule)
        return float(np.mean(scores(sc, c, first, n)))

    val = {m: mean(VALIDATION_FIRST, m) for m in margins}
    best = max(val, key=val.get)
    return {
        "validation": {
            "greedy": mean(VALIDATION_FIRST, None),
            **{str(m): v for m, v in val.items()},
        },
        "margin": best,
        "test": scores(sc, policy(sim, heads, best, seed, rule), 0, n),
        "greedy": scores(sc, greedy(sim, seed), 0, n),
        "test_by_margin": {str(m): mean(0, m) for m in margins},
    }


def load_run(run: Path) -> tuple[dict[str, AdvantageHead], dict]:
    """A fitted run's heads (``run``/heads.pt) and its result.json settings."""
    for f in ("result.json", "heads.pt"):
        if not (run / f).exists():
            raise SystemExit(f"rollout_distil: no {f} in {run} (not a fitted run)")
    return load_heads(run / "heads.pt"), json.loads((run / "result.json").read_text())


def evaluate_heads(
    sc: Scenario, out: Path, margins: list[float], first: int, n: int, more: list[Path] = (),
    tag: str = "", pessimism: float = 0.0,
) -> Path:  # fmt: skip
    """A fitted run's heads (``out``/heads.pt, its result.json settings), joined by the heads of
    the runs ``more`` (other decisions, the same ``rule``), at every margin on evaluation
    episodes first..first+n-1, paired by episode with greedy (same seeds, streams; the tie-breaks
    are ``out``'s seed's). Writes and returns ``out``/eval_FIRST_N.json, with ``+<name>`` of
    every run of ``more`` and ``_<tag>`` (say the scenario evaluated) before the suffix;
    ``pessimism`` != 0: every head acts on its members' mean - pessimism sd
    (AdvantageHead.q_values), ``_p<pessimism>`` in the name."""
    heads, res = load_run(out)
    rule = res.get("rule", True)
    source = dict.fromkeys(heads, str(out))
    for run in more:
        extra, r = load_run(run)
        if r.get("rule", True) != rule:
            raise SystemExit(
                f"rollout_distil: --with {run}: rule={r.get('rule', True)}, {out} has "
                f"rule={rule}; the heads must read the same inputs"
            )
        both = sorted(set(extra) & set(heads))
        if both:
            raise SystemExit(f"rollout_distil: --with {run}: heads of {both} twice")
        heads.update(extra)
        source.update(dict.fromkeys(extra, str(run)))
    for h in heads.values():
        h.pessimism = pessimism
    print(f"heads: {sorted(heads)} (the rest follow greedy)", flush=True)
    sim = Simulator(sc, batch_size=1, seed=0)
    g = np.array(scores(sc, greedy(sim, res["seed"]), first, n))
    rows = {"greedy": mean_ci(g).fmt()}
    print(f"greedy (episodes {first}-{first + n - 1}): {mean_ci(g).fmt()}", flush=True)
    for m in margins:
        v = np.array(scores(sc, policy(sim, heads, m, res["seed"], rule), first, n))
        ratio = mean_ci(v / g)
        rows[str(m)] = {"mean": mean_ci(v).fmt(), "ratio": ratio.fmt(3),
                        "better": int((v > g).sum()), "scores": v.tolist()}  # fmt: skip
        print(f"margin {m:g}: {mean_ci(v).fmt()}  ratio {ratio.fmt(3)}  better in "
              f"{int((v > g).sum())} of {n}", flush=True)  # fmt: skip
    rows["greedy_scores"] = g.tolist()
    rows["heads"] = source
    rows["pessimism"] = pessimism
    tag = (f"_{tag}" if tag else "") + (f"_p{pessimism:g}" if pessimism else "")
    path = out / f"eval_{first}_{n}{''.join(f'+{r.name}' for r in more)}{tag}.json"
    path.write_text(json.dumps(rows, indent=1))
    return path


def agent_rows(
    c: dict[str, np.ndarray], rule: bool, idx: np.ndarray | None = None
) -> tuple[np.ndarray, ...]:
    """One decision's collected columns (slots, agents, ...) as agent-rows of the slots ``idx``
    (default all): inputs (the features, then the rule block with ``rule``), gains, their SEs,
    masks (rows, A) and greedy's actions (rows,)."""
    idx = np.arange(c["x"].shape[0]) if idx is None else idx
    x = np.concatenate([c["x"], c["r"]], axis=-1) if rule else c["x"]
    n = len(idx) * c["x"].shape[1]
    flat = [a[idx].reshape(n, -1) for a in (x, c["g"], c["s"], c["m"])]
    return (*flat, c["a"][idx].reshape(n))


def load_data(path: Path, rule: bool) -> dict[str, dict[str, np.ndarray]]:
    """A collected ``data.npz`` (:func:`collect`'s columns per decision)."""
    if not path.exists():
        raise SystemExit(f"rollout_distil: no collected data at {path}")
    z = np.load(path)
    data = {d: {k: z[f"{d}_{k}"] for k in COLS if f"{d}_{k}" in z} for d in DECIDED}
    data = {d: c for d, c in data.items() if c}  # the decisions collected (``--plan``)
    if rule and any("r" not in c for c in data.values()):
        raise SystemExit(f"rollout_distil: {path} has no rule block; use --no-rule")
    return data


def fit_prefix(data: dict[str, dict[str, np.ndarray]], args: argparse.Namespace, T: int) -> int:
    """Cut ``data`` (in place) to the rows of the first ``args.fit_episodes`` collected
    episodes; returns the environment-slots greedy played to collect them (episodes of T
    slots). The rows of a ``--label-slots k`` collection are k slots per episode, in episode
    order."""
    if args.episodes == 0:
        if len(args.pool) != 1:
            raise SystemExit(
                "rollout_distil: --fit-episodes with --episodes 0 needs one --pool run"
            )
        src = json.loads((args.pool[0] / "result.json").read_text())
        seed, k = src["seed"], src.get("label_slots")
    else:
        if args.pool:
            raise SystemExit("rollout_distil: --fit-episodes cannot take --pool runs")
        seed, k = args.seed, args.label_slots
    if k is None:
        raise SystemExit("rollout_distil: --fit-episodes needs a --label-slots collection")
    n_slots = min(c["x"].shape[0] for c in data.values())
    n = args.fit_episodes
    if not 2 <= n <= n_slots // k:
        raise SystemExit(f"rollout_distil: --fit-episodes={n}: must be in [2, {n_slots // k}] "
                         "(the episodes collected)")  # fmt: skip
    for d, c in data.items():
        data[d] = {key: v[: n * k] for key, v in c.items()}
    return played_slots(seed, n, T, k)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--episodes", type=int, default=40,
                    help="training episodes collected (0 with --pool: none)")  # fmt: skip
    ap.add_argument("--horizon", type=int, default=8)
    ap.add_argument("--mc", type=int, default=4)
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--eval-episodes", type=int, default=10)
    ap.add_argument("--margins", type=float, nargs="+", default=[0.0, 25.0, 50.0, 100.0, 200.0])
    ap.add_argument("--rule", action=argparse.BooleanOptionalAction, default=True,
                    help="the heads also read greedy's action (rule_block)")  # fmt: skip
    ap.add_argument("--hidden", type=int, default=128, help="width of the heads' 2 layers")
    ap.add_argument("--members", type=int, default=1,
                    help="networks per head, fitted on the same rows from their own seeds; "
                    "the head acts on their mean (a deep ensemble)")  # fmt: skip
    ap.add_argument(
        "--label-slots",
        type=int,
        default=None,
        help="label only this many random slots per greedy episode (collect)",
    )
    ap.add_argument("--workers", type=int, default=1,
                    help="processes collecting, and fitting a head's --members (the data and "
                    "heads do not depend on it)")  # fmt: skip
    ap.add_argument(
        "--floor",
        type=float,
        default=None,
        help="gains below -FLOOR are raised to -FLOOR before the fit (bit/J)",
    )
    ap.add_argument(
        "--se-weight",
        type=float,
        default=None,
        metavar="TAU",
        help="weight each gain by TAU^2 / (SE^2 + TAU^2) in the fit, SE its label's standard "
        "error over the futures (bit/J): noisy labels count less",
    )
    ap.add_argument("--plan", nargs="+", choices=DECIDED, default=list(DECIDED),
                    help="the decisions the collecting planner changes and labels")  # fmt: skip
    ap.add_argument("--learn", nargs="+", choices=DECIDED, default=None,
                    help="the decisions the heads act on (default: --plan; the others follow "
                    "greedy)")  # fmt: skip
    ap.add_argument("--pool", type=Path, nargs="*", default=[],
                    help="more run directories whose data.npz is added to the fit")  # fmt: skip
    ap.add_argument("--out", type=Path, default=None, help="default runs/distil/s<seed>")
    ap.add_argument(
        "--fit-episodes",
        type=int,
        default=None,
        help="fit on the first N collected episodes only (a --label-slots collection: this "
        "run's, or with --episodes 0 the one --pool run's): a point of the data curve",
    )
    ap.add_argument(
        "--evaluate",
        type=int,
        nargs=2,
        default=None,
        metavar=("FIRST", "N"),
        help="no collection or fit: evaluate --out's heads at --margins on evaluation "
        "episodes FIRST..FIRST+N-1, paired with greedy (writes eval_FIRST_N.json)",
    )
    ap.add_argument("--with", dest="more", type=Path, nargs="+", default=[],
                    help="with --evaluate: add these fitted runs' heads (other decisions) to "
                    "--out's")  # fmt: skip
    ap.add_argument("--pessimism", type=float, default=0.0, metavar="KAPPA",
                    help="with --evaluate: heads of several --members act on mean - KAPPA * "
                    "their standard deviation (KAPPA < 0: mean + |KAPPA| sd)")  # fmt: skip
    ap.add_argument("--tag", default="",
                    help="with --evaluate: write eval_FIRST_N_TAG.json (another "
                    "scenario)")  # fmt: skip
    ap.add_argument("env", nargs="*", metavar="key=value", help="scenario overrides")
    args = ap.parse_args()
    if args.horizon < 1 or args.mc < 2 or args.epochs < 1 or args.hidden < 1:
        raise SystemExit("rollout_distil: --horizon >= 1, --mc >= 2, --epochs, --hidden >= 1")
    if args.members < 1:
        raise SystemExit(f"rollout_distil: --members={args.members}: must be >= 1")
    if args.workers < 1:
        raise SystemExit(f"rollout_distil: --workers={args.workers}: must be >= 1")
    if args.se_weight is not None and not args.se_weight > 0:
        raise SystemExit(f"rollout_distil: --se-weight={args.se_weight}: must be > 0 (bit/J)")
    if args.floor is not None and args.floor < 0:
        raise SystemExit("rollout_distil: --floor must be >= 0 (gains below -FLOOR are raised)")
    if args.episodes < 2 and not (args.episodes == 0 and args.pool):
        raise SystemExit("rollout_distil: --episodes >= 2 (or 0 with --pool: fit the pooled data)")
    if not np.isfinite(args.pessimism):
        raise SystemExit(f"rollout_distil: --pessimism={args.pessimism}: must be finite")
    if any(m < 0 for m in args.margins):
        raise SystemExit("rollout_distil: --margins must be >= 0")
    args.learn = args.learn or list(args.plan)
    torch.set_num_threads(1)
    over = env_overrides(tuple(kv.split("=", 1)) for kv in args.env)
    sc = Scenario(**over)
    if args.label_slots is not None and not 1 <= args.label_slots <= sc.T:
        raise SystemExit(
            f"rollout_distil: --label-slots={args.label_slots}: must be in [1, T={sc.T}]"
        )
    out = args.out or Path("runs/distil") / f"s{args.seed}"
    if args.evaluate is not None:
        if args.tag and not args.tag.replace("-", "").replace("_", "").isalnum():
            raise SystemExit(f"rollout_distil: --tag={args.tag!r}: letters, digits, - and _ only")
        evaluate_heads(sc, out, args.margins, *args.evaluate, more=args.more, tag=args.tag,
                       pessimism=args.pessimism)  # fmt: skip
        return
    if args.more or args.tag or args.pessimism:
        raise SystemExit("rollout_distil: --with, --tag and --pessimism need --evaluate")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    data_file = out / "data.npz"
    if args.episodes == 0:  # nothing collected here: the pooled runs only
        data: dict[str, dict[str, np.ndarray]] = {}
    elif data_file.exists():
        data = load_data(data_file, args.rule)
        print(f"loaded {data_file}")
    else:
        data = collect(sc, args.seed, args.episodes, args.horizon, args.mc, plan=tuple(args.plan),
                       label_slots=args.label_slots, workers=args.workers)  # fmt: skip
        tmp = out / "data.tmp.npz"
        np.savez_compressed(tmp, **{f"{d}_{k}": v for d, c in data.items() for k, v in c.items()})
        tmp.replace(data_file)
    for extra in args.pool:  # more collected runs, appended before this one's rows
        more = load_data(extra / "data.npz", args.rule)
        for d, c in more.items():
            mine = data.get(d)
            data[d] = c if mine is None else {
                k: np.concatenate([c[k], v]) for k, v in mine.items() if k in c
            }  # fmt: skip
    t_collect = time.perf_counter() - t0
    env_slots = fit_prefix(data, args, sc.T) if args.fit_episodes is not None else None
    heads, fit = {}, {}
    missing = sorted(set(args.learn) - set(data))
    if missing:
        raise SystemExit(f"rollout_distil: the data hold no gains of {missing} (see --plan)")
    for i, d in enumerate(args.learn):
        x, g, se, m, _ = agent_rows(data[d], args.rule)
        w = None if args.se_weight is None else args.se_weight**2 / (se**2 + args.se_weight**2)
        n_rows = len(x)
        floor = None if args.floor is None else -args.floor
        heads[d], fit[d] = fit_head(
            x, g, m, args.hidden, seeds.decision_seed(args.seed, d), args.seed + i, args.epochs,
            args.rule, args.members, floor, w, args.workers,
        )  # fmt: skip
        print(f"fit {d}: rows {n_rows}, mse train {fit[d][0]:.0f} held-out {fit[d][1]:.0f} "
              f"(target rms {heads[d].scale:.0f})", flush=True)  # fmt: skip
    torch.save(
        {d: {**h.state_dict(), "rule": args.rule} for d, h in heads.items()}, out / "heads.pt"
    )
    t_fit = time.perf_counter() - t0
    res = {
        "seed": args.seed, "episodes": args.episodes, "fit_episodes": args.fit_episodes,
        "env_slots": env_slots if env_slots is not None
        else played_slots(args.seed, args.episodes, sc.T, args.label_slots),
        "fit_slots": {d: int(data[d]["x"].shape[0]) for d in args.learn},
        "horizon": args.horizon, "mc": args.mc, "plan": args.plan, "wall_collect_s": t_collect,
        "wall_fit_s": t_fit - t_collect, "fit_mse": fit,
        "rule": args.rule, "hidden": args.hidden, "members": args.members, "learn": args.learn,
        "pool": [str(p) for p in args.pool], "label_slots": args.label_slots,
        "floor": args.floor, "se_weight": args.se_weight, "workers": args.workers,
        **choose_and_test(sc, heads, args.margins, args.seed, args.eval_episodes, args.rule),
    }  # fmt: skip
    res["wall_s"] = time.perf_counter() - t0
    test, g, val, n = res["test"], res["greedy"], res["validation"], args.eval_episodes
    (out / "result.json").write_text(json.dumps(res, indent=1))
    print(f"validation (episodes {VALIDATION_FIRST}-{VALIDATION_FIRST + n - 1}): "
          + ", ".join(f"{m} {v:.1f}" for m, v in val.items()))  # fmt: skip
    print(f"test (episodes 0-{n - 1}), margin {res['margin']:g}: {mean_ci(test).fmt()}  "
          f"greedy {mean_ci(g).fmt()}  ratio {np.mean(test) / np.mean(g):.3f}")  # fmt: skip
    by = res["test_by_margin"]
    print("test by margin: " + ", ".join(f"{m} {v:.1f}" for m, v in by.items()))
    print(f"wall: collect {t_collect:.0f} s, total {res['wall_s']:.0f} s")


if __name__ == "__main__":
    main()
