"""Why a distilled head does not beat greedy: label noise, layouts, or the fit's objective?

    python scripts/distil_diagnose.py runs/distil_lt/s40 [--decision lt] [--floor 50]
        [--epochs 30] [--seed 0]

Reads a ``scripts/rollout_distil.py`` run directory (``data.npz``, ``result.json``) and, for one
decision, measures on the gains of the non-greedy valid actions (bit/J over the horizon):

* **Label noise.** A label is the mean paired gain over the planner's futures; its noise
  variance is its squared standard error (stored with it). ``E[label^2] - E[se^2]`` is the
  variance of the true gains around 0, so the share of noise in the labels is measured, not
  argued.
* **Layouts or slots.** The devices are static within an episode, so an episode's slots share
  one layout. The head (the run's width, ``--epochs``) is refitted twice: holding out 10% of
  the *episodes*, and holding out 10% of the *slots* (the same number of rows, drawn from every
  episode). If the slot split generalises and the episode split does not, the head learns the
  layouts it was trained on, not the rule behind the gains.
* **What acting gets.** For each fit and margin m: the share of agent-rows where the head
  deviates from greedy (its best valid action's predicted gain beats greedy's by more than m),
  the mean true-ish gain (the label) of those deviations, and their sum per agent-row, against
  the oracle (the mean of the best label when positive: an upward-biased bound).

``--floor F`` raises the gains below -F before fitting (``rollout_distil.py --floor``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).absolute().parent))

import rollout_distil as rd  # noqa: E402  (the script's head, data loader and agent rows)

from rldc.run.seeds import decision_seed  # noqa: E402

MARGINS = (0.0, 25.0, 50.0, 100.0, 200.0)


def measure(p: np.ndarray, g: np.ndarray, s: np.ndarray, m: np.ndarray, a: np.ndarray) -> dict:
    """R^2 of the predictions ``p`` on the true gains (noise removed) and acting's value."""
    n = len(a)
    m = m.astype(bool)
    alt = m.copy()
    alt[np.arange(n), a] = False
    G, S, P = g[alt], s[alt], p[alt]
    noise = float(np.mean(S**2))
    true2 = float(np.mean(G**2)) - noise
    out = {"noise_share": noise / float(np.mean(G**2)),
           "r2_true": 1.0 - (float(np.mean((P - G) ** 2)) - noise) / true2}  # fmt: skip
    pm = np.where(m, p, -np.inf)
    best = pm.argmax(axis=1)
    adv = pm[np.arange(n), best] - p[np.arange(n), a]
    for marg in MARGINS:
        dev = (best != a) & (adv > marg)
        gain = g[np.arange(n), best][dev]
        out[f"m{marg:g}"] = (float(dev.mean()), float(gain.mean()) if dev.any() else 0.0,
                             float(gain.sum() / n))  # fmt: skip
    out["oracle"] = float(np.maximum(np.where(m, g, -np.inf).max(axis=1), 0.0).mean())
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--decision", default=None, help="default: the run's first learned decision")
    ap.add_argument("--floor", type=float, default=None)
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    res = json.loads((args.run / "result.json").read_text())
    if res.get("pool"):
        raise SystemExit(f"distil_diagnose: {args.run} is a pooled fit; its episodes are unknown")
    d = args.decision or res["learn"][0]
    c = rd.load_data(args.run / "data.npz", res["rule"])[d]
    S = c["x"].shape[0]
    T = res.get("label_slots") or (S // res["episodes"] if res.get("episodes") else 100)
    rng = np.random.default_rng(args.seed)
    ep = np.arange(S) // max(T, 1)
    n_ep = int(ep.max()) + 1
    splits = {
        "episodes": np.isin(ep, rng.permutation(n_ep)[: max(1, n_ep // 10)]),
        "slots": rng.random(S) < 0.1,
    }
    floor = None if args.floor is None else -args.floor
    print(f"{args.run} {d}: {S} slots, {n_ep} episodes (layouts), floor {args.floor}")
    for name, held in splits.items():
        tr = rd.agent_rows(c, res["rule"], np.flatnonzero(~held))
        ho = rd.agent_rows(c, res["rule"], np.flatnonzero(held))
        h = rd.AdvantageHead(tr[0].shape[1], tr[1].shape[1], res["hidden"],
                             seed=decision_seed(args.seed, d))  # fmt: skip
        h.fit(tr[0], tr[1], tr[3], args.epochs, seed=args.seed, floor=floor, held_out=0.0)
        for part, rows in (("fit rows", tr), ("held-out", ho)):
            p = h.q_values(rows[0], np.ones_like(rows[3], dtype=bool))
            r = measure(p, *rows[1:])
            acts = "; ".join(
                f"m{m:g}: {r[f'm{m:g}'][0]:.3f} dev, {r[f'm{m:g}'][1]:+.0f}/dev, "
                f"{r[f'm{m:g}'][2]:+.1f}/row" for m in MARGINS
            )  # fmt: skip
            print(f"split by {name}, {part}: noise {r['noise_share']:.1%} of E[label^2], "
                  f"R2(true) {r['r2_true']:.3f}; {acts}; oracle {r['oracle']:.1f}/row",
                  flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
