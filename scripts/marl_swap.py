"""Where a face learner's run (learner=mappo, learner=qmix) loses to greedy, decision by decision:
its policy with one decision at a time played by greedy's rule, on the same evaluation episodes
(``python scripts/marl_swap.py runs/<run> --episodes 50``). Prints one markdown row per variant:
E^effi (bit/J, mean +- 95% CI over episodes), the paired ratio to greedy, captured requests and
conflicts per slot. A swapped follower rule reads the slot's leader moves, as the coordinator's
followers do."""

from __future__ import annotations

import argparse

import numpy as np

from rldc.algos.coordinator import GUIDE_RULES
from rldc.algos.rules import RULES
from rldc.learners.torchrl_parts import HeadsPolicy, greedy_policy
from rldc.model.decisions import DECISIONS, FOLLOWER_DECISIONS
from rldc.run import seeds
from rldc.run.evaluation import evaluate_episodes, load_run
from rldc.run.stats import ci95
from rldc.sim.plan import leader_next_cell, with_plan

KEYS = ("captured", "conflicts")  # per slot, from the slot records (the table's last columns)


class Swapped(HeadsPolicy):
    """The learned heads, with the decisions of ``rules`` played by those rules."""

    def __init__(self, sim, nets, device, rules: dict[str, str], rng, blind=False,  # noqa: ANN001
                 order="simultaneous") -> None:  # noqa: ANN001  # fmt: skip
        super().__init__(sim, nets, device, order)
        self.rules, self.rng, self.blind = rules, rng, blind  # blind: followers' rules unplanned

    def on(self, sim):  # noqa: ANN001, ANN201
        return Swapped(sim, self.nets, self.device, self.rules, self.rng, self.blind, self.order)

    def adjust(self, obs, a, groups):  # noqa: ANN001, ANN201
        side = self.sim.Gc if self.sim.sc.flat else self.sim.sc.G
        for d, rule in self.rules.items():
            if ("follower" if d in FOLLOWER_DECISIONS else "leader") not in groups:
                continue
            o = obs
            if d in FOLLOWER_DECISIONS and not self.blind:
                o = with_plan(obs, leader_next_cell(obs, a["er"], a["lt"], side))
            a[d] = RULES[d][rule](self.sim, o, self.rng)
        return a


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run")
    ap.add_argument("--episodes", type=int, default=50)
    args = ap.parse_args()
    lr = load_run(args.run)
    esim, pol = lr.evaluator()
    rng = seeds.rules_rng(lr.config["seed"])

    def play(p):  # noqa: ANN001, ANN202
        res = evaluate_episodes(esim, p, args.episodes, {"rules": rng})
        rec = [np.mean([r["record"][f"record/{k}"] for r in res]) for k in KEYS]
        return np.array([r["ee_mean"] for r in res]), rec

    g, (gc, gk) = play(greedy_policy(esim, rng))
    variants = {"none": {}, **{d: {d: GUIDE_RULES[d]} for d in DECISIONS},
                "lt+ft": {d: GUIDE_RULES[d] for d in ("lt", "ft")},
                "ft, not seeing the leader's move": {"ft": GUIDE_RULES["ft"]}}  # fmt: skip
    print("| greedy's rule for | E^effi (bit/J) | ratio to greedy | captured | conflicts |")
    print("|---|---|---|---|---|")
    for name, rules in variants.items():
        v, (c, k) = play(Swapped(esim, pol.nets, pol.device, rules, rng, "not seeing" in name,
                                 pol.order))  # fmt: skip
        r = v / g
        print(f"| {name} | {v.mean():.1f} ± {ci95(v.tolist()):.1f} | {r.mean():.3f} ± "
              f"{ci95(r.tolist()):.3f} | {c:.2f} | {k:.2f} |")  # fmt: skip
    print(f"| (greedy) | {g.mean():.1f} ± {ci95(g.tolist()):.1f} | 1 | {gc:.2f} | {gk:.2f} |")


if __name__ == "__main__":
    main()
