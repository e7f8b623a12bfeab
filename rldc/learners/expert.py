"""Expert iteration: approximate policy iteration with the rollout planner as the teacher.

``rldc-train learner=expert`` (:class:`ExpertConfig`). A run is a sequence of rounds, each an
actor / learner / evaluator cycle:

1. **Collect** (the actor). The current policy (round 0: the greedy heuristic) plays
   ``layouts`` training episodes, each a new device layout (the run's training environment
   seeds, disjoint from the evaluation episodes); in each, ``label_slots`` slots drawn at random
   are labelled by the rollout planner (:mod:`rldc.algos.labels`): every valid action of every
   agent of the learned decisions gets its paired gain over the greedy rule's action, the other
   agents keeping the current policy's actions and the rollouts continuing with the current
   policy. From round 1 on the planner's base policy is the learned policy, so a round is one
   step of approximate policy iteration (Bhattacharya et al., CoRL 2020). The episode stops
   after its last labelled slot. Work is split in shards of ``shard`` episodes (a checkpoint
   after each), run in ``workers`` processes; the labels are the same for any number of
   workers (every stream is per episode).
2. **Fit** (the learner). One :class:`rldc.learners.distilled.AdvantageHead` per learned decision,
   shared by its agents, regresses the gains of the valid actions on the agent's DQN features and
   the rule block (masked MSE), on the labels of the last ``window`` rounds (0: all rounds).
3. **Evaluate** (the evaluator). The acting margin is chosen among ``margins`` on validation
   episodes (evaluation episodes ``validation_first``.., disjoint from the test episodes 0.. and
   from every collection layout); the policy is then evaluated on the run's evaluation episodes,
   paired with greedy on the same episodes and tie-break streams.

Acting reads the observation only (the features, the rule block, greedy's rules) and makes no
rollouts. The teacher is ``observed`` by default: the planner reads what an observation carries
plus the model's dynamics (devices drawn inside their observed cells, the type ranking estimated
from last slot's requests); ``privileged`` lets it read the true ranking and exact positions.

The decisions not in ``decisions`` follow the greedy heuristic's rules (or the algo's rule).
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rldc.algos.coordinator import fixed_by_scenario
from rldc.algos.labels import ShardJob, collect_shard, join_rows
from rldc.learners.base import (
    LearnerConfig,
    TrainerError,
    _bad,
    _bool,
    _int_at_least,
    _one_of,
    _real,
)

__all__ = [
    "ExpertConfig", "ExpertTrainer", "LABELS", "TEACHERS", "choose_margin", "load_labels",
    "save_labels",
]  # fmt: skip

#: learner.teacher -> the planner's (popularity, positions) readings (rldc.algos.rollout).
TEACHERS = {"observed": ("estimated", "cell"), "privileged": ("known", "exact")}
ENGINES = ("local", "ray")
PLANNABLE = ("lt", "dc", "ft", "td")
# Tags (the project's families: eval/, losses/, charts/ and this learner's expert/).
T_RATIO = "eval/ratio_greedy"  # mean of per-episode ratios to greedy on the same episodes
T_RATIO_OF_MEANS = "eval/ratio_of_means"
T_GREEDY = "eval/greedy_ee"
T_LABELS = "expert/labelled_slots"  # labelled agent-slots collected in the round, per decision
T_PLANNER = "expert/planner_slots"  # model slots the planner simulated so far
T_GAIN = "expert/planner_gain"  # mean best gain over the played action per labelled agent-slot
T_MARGIN = "expert/margin"
T_KEPT = "expert/kept"  # + _<d>: 1 if the decision's head was kept by learner.prune, else 0
T_WALL = "charts/wall_"  # + phase: collect, fit, evaluate (s)
EVAL_EE = "eval/ee"  # rldc.run.metrics.EVAL_EE (a test holds them equal)


@dataclass
class ExpertConfig(LearnerConfig):
    """Expert iteration (module docstring). Budgets: ``rounds`` x ``layouts`` episodes of which
    ``label_slots`` slots each are labelled with ``mc`` futures of ``horizon`` slots."""

    kind: str = "expert"
    # collect-fit-evaluate cycles; a second round (twice the labels, the learned policy as the
    # planner's base) measured no gain at the paper scale (docs/expert.md), hence one
    rounds: int = 1
    layouts: int = 4000  # collection episodes per round (one device layout each)
    label_slots: int = 8  # labelled slots per collection episode
    # learned decisions; DC and FT heads lose to greedy's rules on new layouts at this budget
    # (docs/expert.md), so they follow the rules unless named here
    decisions: list[str] = field(default_factory=lambda: ["lt"])
    horizon: int = 8  # planner horizon (slots)
    mc: int = 8  # planner futures per label (>= 2: a paired SE)
    teacher: str = "observed"  # or "privileged" (TEACHERS)
    window: int = 0  # rounds of labels a fit reads (0: all rounds so far)
    hidden: int = 128  # width of a head's two hidden layers
    members: int = 1  # networks per head (a deep ensemble acting on their mean)
    epochs: int = 30  # passes over the labels per fit
    # acting margins (bit/J over the horizon) to choose from on the validation episodes
    margins: list[float] = field(default_factory=lambda: [0.0, 25.0, 50.0, 100.0])
    validation_episodes: int = 50  # evaluation episodes validation_first.. choose the margin
    # after the margin: drop each head whose decision plays no better than greedy's rule on the
    # validation episodes (in `decisions` order; then the margin is chosen again)
    prune: bool = False
    # then each kept head's own margin, in `decisions` order, among these values and the margin
    # chosen (the others fixed), on the validation episodes; []: one margin for every head
    decision_margins: list[float] = field(default_factory=list)
    validation_first: int = 1000
    shard: int = 200  # collection episodes per unit of work (a checkpoint after each)
    workers: int = 1  # collection processes (labels identical for any number)
    engine: str = "local"  # "local" (processes) or "ray"

    def validate(self) -> None:
        super().validate()
        for key in ("rounds", "layouts", "label_slots", "horizon", "hidden", "members", "epochs",
                    "shard", "workers"):  # fmt: skip
            _int_at_least(key, getattr(self, key), 1)
        _int_at_least("mc", self.mc, 2)
        _int_at_least("window", self.window, 0)
        _int_at_least("validation_first", self.validation_first, 0)
        _int_at_least("validation_episodes", self.validation_episodes, 0)
        d = self.decisions
        if (not isinstance(d, list) or not d or len(set(d)) != len(d)
                or any(x not in PLANNABLE for x in d)):  # fmt: skip
            _bad("decisions", d, f"a non-empty list of distinct decisions of {list(PLANNABLE)}")
        m = self.margins
        if not isinstance(m, list) or not m:
            _bad("margins", m, "a non-empty list of numbers >= 0 (bit/J over the horizon)")
        for v in m:
            _real("margins", v, lambda x: x >= 0.0, "a list of numbers >= 0 (bit/J)")
        if len(m) > 1 and self.validation_episodes < 1:
            _bad("validation_episodes", self.validation_episodes,
                 ">= 1 when several margins are to be chosen from")  # fmt: skip
        dm = self.decision_margins
        if not isinstance(dm, list):
            _bad("decision_margins", dm, "a list of numbers >= 0 (bit/J over the horizon)")
        for v in dm:
            _real("decision_margins", v, lambda x: x >= 0.0, "a list of numbers >= 0 (bit/J)")
        if dm and self.validation_episodes < 1:
            _bad("validation_episodes", self.validation_episodes,
                 ">= 1 with decision_margins")  # fmt: skip
        _bool("prune", self.prune)
        if self.prune and self.validation_episodes < 1:
            _bad("validation_episodes", self.validation_episodes, ">= 1 with prune=true")
        _one_of("teacher", self.teacher, tuple(TEACHERS))
        _one_of("engine", self.engine, ENGINES)
        if self.engine == "ray":
            try:
                import ray  # noqa: F401
            except ImportError:
                _bad("engine", self.engine, "'local', or 'ray' with ray installed "
                     '(pip install -e ".[ray]")')  # fmt: skip

    def make_trainer(
        self, c: dict[str, Any], device: str, *, scenario: Any, streams: Any
    ) -> ExpertTrainer:
        return ExpertTrainer(self, c, scenario, streams)


# ---------------------------------------------------------------------------- the policy
def learned_sources(algo: dict[str, Any], decisions: list[str]) -> dict[str, str]:
    """Decision -> source: ``learn`` where the algo learns it and the expert learns it, the
    greedy rule where the algo learns it and the expert does not, the algo's rule otherwise."""
    from rldc.algos.coordinator import GUIDE_RULES
    from rldc.model.decisions import DECISIONS

    out = {}
    for d in DECISIONS:
        src = algo.get(d, "learn")
        out[d] = ("learn" if d in decisions else GUIDE_RULES[d]) if src == "learn" else src
    return out


def make_policy(sim: Any, heads: dict[str, Any], sources: dict[str, str],
                margin: float | dict[str, float], rng: np.random.Generator) -> Any:  # fmt: skip
    """The expert policy on ``sim``: greedy's rules, and for each decision with a head its
    anchored argmax over greedy's action (margin 0: the argmax; a dict: each head's own
    margin). No heads: the greedy policy (round 0). Reads the observation only: the DQN
    features and the rule block."""
    from rldc.algos.advantage import rule_block
    from rldc.algos.coordinator import Coordinator
    from rldc.envs.features import EncoderCache

    src = {d: (s if s != "learn" or d in heads else _greedy(d)) for d, s in sources.items()}
    encoder = EncoderCache()

    def state_fn(obs: dict, s: Any, role: str | None = None) -> dict[str, np.ndarray]:
        out = encoder(s)(obs, role)
        return {d: np.concatenate([x, rule_block(s, obs, d)], axis=-1) if d in heads else x
                for d, x in out.items()}  # fmt: skip

    learned = any(v == "learn" for v in src.values())
    # a head whose decision a rule plays (load_run(algo={d: rule})) has no margin to use
    anchor = ({d: m for d, m in margin.items() if src.get(d) == "learn"}
              if isinstance(margin, dict) else float(margin))  # fmt: skip
    return Coordinator(
        sim, src, (lambda dec, s: heads[dec.name]) if learned else None, rng=rng,
        state_fn=state_fn, anchor=anchor,
    )  # fmt: skip


def _greedy(d: str) -> str:
    from rldc.algos.coordinator import GUIDE_RULES

    return GUIDE_RULES[d]


def build_policy(
    heads: dict[str, dict], sources: dict[str, str], margin: float | dict[str, float], sim: Any,
    rng: np.random.Generator,
) -> Any:  # fmt: skip
    """:func:`make_policy` from the heads' state dicts (what a collection worker receives)."""
    return make_policy(sim, heads_from_state(heads), sources, margin, rng)


def heads_from_state(state: dict[str, dict]) -> dict[str, Any]:
    """AdvantageHeads rebuilt from their state dicts (widths from the weights)."""
    from rldc.learners.distilled import AdvantageHead

    out = {}
    for d, sd in state.items():
        (h, n_in), n_out = sd["net"]["0.weight"].shape, sd["net"]["4.weight"].shape[0]
        out[d] = AdvantageHead(n_in, n_out, h, members=1 + len(sd.get("members", [])))
        out[d].load_state_dict(sd)
    return out


# ---------------------------------------------------------------------------- collection
def _join(results: list[dict[str, Any]], decisions: list[str]) -> dict[str, Any]:
    return {
        "rows": join_rows([r["rows"] for r in results], decisions),
        "env_slots": sum(r["env_slots"] for r in results),
        "planner_slots": sum(r["planner_slots"] for r in results),
    }


class _Engine:
    """Runs shard jobs: in this process (workers = 1), in spawned local processes, or on Ray
    (a lost worker's task is retried there; a local worker's death stops the run in one line,
    the checkpoint of the last complete shard kept)."""

    def __init__(self, kind: str, workers: int) -> None:
        self.kind, self.workers = kind, workers
        self._pool: Any = None

    def map(self, jobs: list[Any]) -> list[dict[str, Any]]:
        if self.kind == "ray":
            import ray

            if not ray.is_initialized():
                ray.init(num_cpus=self.workers, include_dashboard=False, log_to_driver=False)
            task = ray.remote(max_retries=3, num_cpus=1)(collect_shard)
            return ray.get([task.remote(j) for j in jobs])
        if self.workers == 1 or len(jobs) == 1:
            return [collect_shard(j) for j in jobs]
        if self._pool is None:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            # Spawn, not fork: a fork of a process with torch's threads can deadlock. An
            # executor, not multiprocessing.Pool: a Pool whose worker is killed waits forever
            # for the lost task, an executor raises BrokenProcessPool.
            self._pool = ProcessPoolExecutor(self.workers, mp_context=mp.get_context("spawn"))
        try:
            return list(self._pool.map(collect_shard, jobs))
        except Exception as err:
            self.close()
            raise TrainerError(
                f"a collection worker failed ({type(err).__name__}: {err}); the run keeps its "
                "last complete shard: continue it with train.resume=<run directory>"
            ) from err

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None


# ---------------------------------------------------------------------------- fitting
def fit_heads(
    rows: list[dict[str, dict[str, np.ndarray]]], decisions: list[str], cfg: ExpertConfig,
    seeds: dict[str, int],
) -> tuple[dict[str, Any], dict[str, tuple[float, float]]]:  # fmt: skip
    """One head per decision fitted on the rounds' rows (features + rule block -> gains over
    greedy's action); returns the heads and their (train, held-out) MSE in (bit/J)^2. The last
    10% of the rows (the last episodes collected) are held out."""
    from rldc.learners.distilled import AdvantageHead

    heads, mse = {}, {}
    for d in decisions:
        cols = {k: np.concatenate([r[d][k] for r in rows]) for k in ("x", "r", "g", "m")}
        n = cols["x"].shape[0] * cols["x"].shape[1]
        x = np.concatenate([cols["x"], cols["r"]], axis=-1).reshape(n, -1)
        g = cols["g"].reshape(n, -1)
        m = cols["m"].reshape(n, -1)
        s = seeds[d]
        head = AdvantageHead(x.shape[1], g.shape[1], cfg.hidden, seed=s, rule=True,
                             members=cfg.members)  # fmt: skip
        mse[d] = head.fit(x, g, m, cfg.epochs, seed=s + 1)
        heads[d] = head
    return heads, mse


HEADS = "heads.pt"  # the last fit's heads, in the run directory (learner=distilled plays them)


def save_heads(heads: dict[str, dict], path: Any) -> None:
    """Write the heads' state dicts as a ``heads.pt`` (what ``distilled.load_heads`` reads),
    atomically: a temporary file in the same directory, then ``os.replace``."""
    import os

    import torch

    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(heads, tmp)
    os.replace(tmp, path)


def choose_margin(
    play: Callable[[float], Sequence[float]], margins: Sequence[float]
) -> tuple[float, dict[float, float]]:  # fmt: skip
    """The acting margin of highest mean E^effi (bit/J) over the validation episodes, where
    ``play(m)`` returns the episodes' E^effi at margin m (the greedy values they would be
    divided by are the same for every margin: a mean of ratios could rank otherwise only by
    weighting episodes unequally). Returns the margin and every margin's mean; ties go to the
    first margin listed."""
    val = {float(m): float(np.mean(play(float(m)))) for m in margins}
    return max(val, key=val.get), val


LABELS = "labels.npz"  # the rounds' labels the last fit read (learner=dqfd's demonstrations)


def save_labels(rounds: list[dict[str, dict[str, np.ndarray]]], path: str | Path) -> None:
    """Write the rounds' label rows (per decision, the columns of :data:`rldc.algos.labels.COLS`
    concatenated over the rounds) as a compressed ``labels.npz`` with keys ``<d>/<column>``,
    atomically."""
    import os

    from rldc.algos.labels import COLS

    path = Path(path)
    arrays = {f"{d}/{c}": np.concatenate([r[d][c] for r in rounds])
              for d in (rounds[0] if rounds else {}) for c in COLS}  # fmt: skip
    tmp = path.with_name(f".{path.name}.tmp.npz")
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)


def load_labels(path: str | Path) -> dict[str, dict[str, np.ndarray]]:
    """The label rows of a ``labels.npz`` (:func:`save_labels`): decision -> column -> array.
    ValueError when the file is missing or not such a file."""
    from rldc.algos.labels import COLS

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{str(path)!r}: no such labels file")
    try:
        with np.load(p, allow_pickle=False) as z:
            out: dict[str, dict[str, np.ndarray]] = {}
            for key in z.files:
                d, c = key.split("/")
                out.setdefault(d, {})[c] = z[key]
    except Exception as err:  # noqa: BLE001 - zip, key and format errors alike: one line
        raise ValueError(f"{str(path)!r}: not a labels file ({type(err).__name__})") from None
    if not out or any(set(cols) != set(COLS) for cols in out.values()):
        raise ValueError(f"{str(path)!r}: not a labels file (columns {list(COLS)} per decision)")
    return out


# ---------------------------------------------------------------------------- the trainer
class ExpertTrainer:
    """The rounds of expert iteration as units of work (:class:`rldc.learners.base.Trainer`):
    each round is ``ceil(layouts / shard)`` collection shards, then one fit-and-evaluate unit."""

    unit = "unit"

    def __init__(self, cfg: ExpertConfig, c: dict[str, Any], scenario: Any, streams: Any) -> None:
        import torch

        self.cfg, self.c, self.streams = cfg, c, streams
        torch.set_num_threads(c["threads"])
        self.sc = scenario
        self.seed = int(c["seed"])
        self.sources = learned_sources(c["algo"], cfg.decisions)
        self.decisions = [d for d in cfg.decisions if self.sources.get(d) == "learn"]
        if not self.decisions:
            _bad("decisions", cfg.decisions, f"decisions that algo={c['algo']['name']} learns")
        self.shards = math.ceil(cfg.layouts / cfg.shard)
        self.engine = _Engine(cfg.engine, cfg.workers)
        self.state: dict[str, Any] = {
            "unit": 0, "env_slots": 0, "planner_slots": 0, "rounds": [], "current": [],
            "heads": {}, "margin": 0.0, "greedy": None, "eval_history": [], "last_eval": [],
            "walls": {"collect": 0.0, "fit": 0.0, "evaluate": 0.0}, "history": [],
        }  # fmt: skip

    # ------------------------------------------------------------------ Trainer protocol
    @property
    def total(self) -> int:
        return self.cfg.rounds * (self.shards + 1)

    @property
    def done(self) -> int:
        return int(self.state["unit"])

    @property
    def global_step(self) -> int:
        return int(self.state["env_slots"])

    def state_dict(self) -> dict[str, Any]:
        return {"expert": self.state}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.state = d["expert"]

    def checkpoint_due(self) -> bool:
        return True  # a unit is minutes of work: every one is kept

    def policy(self, sim: Any) -> tuple[Any, dict[str, np.random.Generator]]:
        heads = heads_from_state(self.state["heads"])
        rng = self.streams.rules_rng(self.seed)
        return make_policy(sim, heads, self.sources, self._margin(), rng), {"rules": rng}

    def _margin(self) -> float | dict[str, float]:
        """The acting margin: one for every head, or each head's (``decision_margins``)."""
        return self.state.get("margins") or self.state["margin"]

    def _greedy_policy(self, sim: Any) -> tuple[Any, dict[str, np.random.Generator]]:
        rng = self.streams.rules_rng(self.seed)
        return make_policy(sim, {}, self.sources, 0.0, rng), {"rules": rng}

    def start(self, ctx: Any, resumed: bool) -> None:
        self.esim = ctx.eval_sim
        if self.state["greedy"] is None and self.c["eval"]["episodes"] > 0:
            t0 = time.perf_counter()
            res = ctx.evaluate(*self._greedy_policy(self.esim))
            self.state["greedy"] = [r["ee_mean"] for r in res]
            self.state["walls"]["evaluate"] += time.perf_counter() - t0
            ctx.log(0, {T_GREEDY: float(np.mean(self.state["greedy"]))})

    def step(self, ctx: Any) -> dict[str, float]:
        r, k = divmod(self.done, self.shards + 1)
        if k < self.shards:
            self._collect(ctx, r, k)
            shown = {"round": float(r), "shard": float(k + 1)}
        else:
            shown = self._fit_and_evaluate(ctx, r)
        self.state["unit"] += 1
        if self.done == self.total:
            self.engine.close()
        return shown

    # ------------------------------------------------------------------ the phases
    def _collect(self, ctx: Any, r: int, k: int) -> None:
        t0 = time.perf_counter()
        cfg = self.cfg
        lo = r * cfg.layouts + k * cfg.shard
        episodes = list(range(lo, min(lo + cfg.shard, (r + 1) * cfg.layouts)))
        blocks = [b.tolist() for b in np.array_split(episodes, cfg.workers) if b.size]
        heads = self.state["heads"]
        build = (functools.partial(build_policy, heads, self.sources, self._margin())
                 if heads else None)  # fmt: skip
        pop, pos = TEACHERS[cfg.teacher]
        S = self.streams
        jobs = [ShardJob(self.sc, self.seed, b, [S.train_seed(self.seed, e) for e in b],
                         [S.collect_rules_rng(self.seed, e) for e in b], self.decisions,
                         cfg.label_slots, cfg.horizon, cfg.mc, pop, pos, build)
                for b in blocks]  # fmt: skip
        out = _join(self.engine.map(jobs), self.decisions)
        self.state["current"].append(out["rows"])
        self.state["env_slots"] += out["env_slots"]
        self.state["planner_slots"] += out["planner_slots"]
        self.state["walls"]["collect"] += time.perf_counter() - t0

    def _fit_and_evaluate(self, ctx: Any, r: int) -> dict[str, float]:
        from rldc.algos.labels import COLS

        cfg, st = self.cfg, self.state
        t0 = time.perf_counter()
        this = {d: {c: np.concatenate([s[d][c] for s in st["current"]]) for c in COLS}
                for d in self.decisions}  # fmt: skip
        st["rounds"].append(this)
        st["current"] = []
        if cfg.window:
            st["rounds"] = st["rounds"][-cfg.window :]
        if not any(this[d]["x"].shape[0] for d in self.decisions):
            raise ValueError("learner.label_slots: the round labelled no slot")
        seeds = {d: self.streams.decision_seed(self.seed, d) + 1009 * r for d in self.decisions}
        heads, mse = fit_heads(st["rounds"], self.decisions, cfg, seeds)
        t1 = time.perf_counter()
        st["walls"]["fit"] += t1 - t0
        scalars: dict[str, float] = {}
        for d in self.decisions:
            scalars[f"losses/fit_{d}"] = mse[d][0]
            if math.isfinite(mse[d][1]):
                scalars[f"losses/heldout_{d}"] = mse[d][1]
            g, m = this[d]["g"], this[d]["m"].astype(bool)
            best = np.where(m, g, -np.inf).max(axis=-1)  # over greedy's action (0 at it)
            scalars[f"{T_LABELS}_{d}"] = float(m.any(axis=-1).sum())
            scalars[f"{T_GAIN}_{d}"] = float(np.maximum(best, 0.0).mean())
        save_labels(st["rounds"], ctx.out / LABELS)
        st["margin"] = self._choose_margin(ctx, heads)
        if cfg.prune:
            heads, st["margin"], kept = self._prune(ctx, heads, st["margin"])
            scalars.update({f"{T_KEPT}_{d}": float(k) for d, k in kept.items()})
        st["margins"] = None
        if cfg.decision_margins and heads:
            st["margins"] = self._decision_margins(ctx, heads, st["margin"])
            scalars.update({f"{T_MARGIN}_{d}": m for d, m in st["margins"].items()})
        st["heads"] = {d: h.state_dict() for d, h in heads.items()}
        save_heads(st["heads"], ctx.out / HEADS)
        values = self._test(ctx)
        st["walls"]["evaluate"] += time.perf_counter() - t1
        scalars.update(self._eval_scalars(values))
        scalars[T_PLANNER] = float(st["planner_slots"])
        scalars[T_MARGIN] = st["margin"]
        for phase, w in st["walls"].items():
            scalars[T_WALL + phase] = w
        ctx.log(self.global_step, scalars)
        mean = float(np.mean(values)) if values else 0.0
        st["eval_history"].append([r + 1, mean, self.global_step])
        st["history"].append({"round": r + 1, "wall_s": ctx.wall(), **scalars})
        return {"ee": mean, "round": float(r + 1)}

    def _validate(self, ctx: Any, heads: dict[str, Any], m: float | dict[str, float]
                  ) -> list[float]:  # fmt: skip
        """E^effi (bit/J) of the policy of ``heads`` at margin ``m`` on the validation episodes."""
        cfg = self.cfg
        rng = self.streams.rules_rng(self.seed)
        pol = make_policy(self.esim, heads, self.sources, m, rng)
        res = ctx.evaluate(pol, {"rules": rng}, cfg.validation_episodes, cfg.validation_first)
        return [x["ee_mean"] for x in res]

    def _choose_margin(self, ctx: Any, heads: dict[str, Any]) -> float:
        cfg = self.cfg
        if len(cfg.margins) == 1:
            return float(cfg.margins[0])
        return choose_margin(lambda m: self._validate(ctx, heads, m), cfg.margins)[0]

    def _decision_margins(self, ctx: Any, heads: dict[str, Any], margin: float
                          ) -> dict[str, float]:  # fmt: skip
        """``learner.decision_margins``: each head's margin in turn (``decisions`` order), the
        others fixed, among those values; the joint ``margin`` kept unless one plays better."""
        per = {d: float(margin) for d in heads}
        best = float(np.mean(self._validate(ctx, heads, per)))
        fixed = fixed_by_scenario(self.esim.sc)  # their heads never act: nothing to choose
        for d in (d for d in self.decisions if d in heads and d not in fixed):
            for m in self.cfg.decision_margins:
                trial = {**per, d: float(m)}
                if trial == per:
                    continue
                v = float(np.mean(self._validate(ctx, heads, trial)))
                if v > best:  # ties keep the margin already chosen
                    per, best = trial, v
        return per

    def _prune(self, ctx: Any, heads: dict[str, Any], margin: float
               ) -> tuple[dict[str, Any], float, dict[str, bool]]:  # fmt: skip
        """``learner.prune``: the heads kept, the margin (chosen again when one was dropped)
        and whether each decision's head was kept."""
        kept = dict(heads)
        best = float(np.mean(self._validate(ctx, kept, margin)))
        for d in self.decisions:  # without d's head: d follows greedy's rule
            trial = {k: h for k, h in kept.items() if k != d}
            v = float(np.mean(self._validate(ctx, trial, margin)))
            if v >= best:  # ties to the rule: a head must pay for its place
                kept, best = trial, v
        if len(kept) < len(heads):  # chosen again; no head left: greedy, margin 0
            margin = self._choose_margin(ctx, kept) if kept else 0.0
        return kept, margin, {d: d in kept for d in self.decisions}

    def _test(self, ctx: Any) -> list[float]:
        if self.c["eval"]["episodes"] < 1:
            return []
        res = ctx.evaluate(*self.policy(self.esim))
        self.state["last_eval"] = [r["ee_mean"] for r in res]
        return self.state["last_eval"]

    def _eval_scalars(self, values: list[float]) -> dict[str, float]:
        if not values:
            return {}
        v, g = np.asarray(values), np.asarray(self.state["greedy"])
        return {EVAL_EE: float(v.mean()), T_RATIO: float((v / g).mean()),
                T_RATIO_OF_MEANS: float(v.mean() / g.mean())}  # fmt: skip

    def summary(self, ctx: Any) -> dict[str, Any]:
        st = self.state
        v, g = np.asarray(st["last_eval"]), np.asarray(st["greedy"] or [])
        out: dict[str, Any] = {
            "eval_ee": [float(x) for x in st["last_eval"]],
            "eval_history": st["eval_history"],  # [round, eval E^effi, env-slots]
            "train_slots": st["env_slots"],
            "env_slots": st["env_slots"],
            "planner_slots": st["planner_slots"],
            "rounds": len(st["eval_history"]),
            "margin": st["margin"],
            "decision_margins": st.get("margins"),  # each head's margin, or None: "margin"
            "heads": HEADS if st["heads"] else None,  # learner=distilled learner.heads=<run>
            "labels": LABELS if st["rounds"] else None,  # learner=dqfd learner.start=<run>
            "wall_by_phase_s": st["walls"],
            "history": st["history"],
        }
        if v.size and g.size == v.size:
            ci95 = ctx.ci95
            out["greedy_ee"] = [float(x) for x in g]
            out["ratio_greedy"] = float((v / g).mean())  # mean of per-episode ratios
            out["ratio_greedy_ci95"] = ci95((v / g).tolist())  # over episodes
            out["ratio_of_means"] = float(v.mean() / g.mean())
        return out
