"""Empirical gap to equilibrium of a trained tabular run: ``python scripts/deviation.py <run dir>``.

Loads the run (config.json + checkpoint.pt), freezes every learner (greedy), then for each learner
type lets ONE agent re-learn its decision alone (continuing from its trained table, with
exploration, every other agent frozen greedy) for ``--episodes`` episodes, and reports that agent's
own mean reward per slot on the evaluation episodes before vs after re-learning, with 95% t
intervals (the gap is paired over evaluation episodes). A gap near 0 means the agent found no
profitable unilateral deviation. Writes ``deviation.json`` and ``deviation.md`` into ``--out``
(default: the run directory). See rldc.analysis.deviation.deviation_study.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).absolute().parent.parent))

from rldc.analysis import deviation  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_dir", type=Path)
    p.add_argument("--episodes", type=int, default=20, help="re-learning episodes per learner")
    p.add_argument("--eval-episodes", type=int, default=10, help="evaluation episodes")
    p.add_argument("--agent", type=int, default=0, help="which agent of each learner type")
    p.add_argument("--epsilon", type=float, default=None, help="default: the run's epsilon")
    p.add_argument("--decisions", nargs="*", default=None, help="default: every learned one")
    p.add_argument("--out", type=Path, default=None, help="default: the run directory")
    a = p.parse_args(argv)
    if a.episodes < 0 or a.eval_episodes < 2:
        raise SystemExit("deviation.py: need --episodes >= 0 and --eval-episodes >= 2")
    res = deviation.deviation_study(
        a.run_dir, episodes=a.episodes, eval_episodes=a.eval_episodes, agent=a.agent,
        epsilon=a.epsilon, decisions=a.decisions,
    )  # fmt: skip
    out = a.out or a.run_dir
    out.mkdir(parents=True, exist_ok=True)
    (out / "deviation.json").write_text(json.dumps(res, indent=2))
    md = "# Unilateral deviation study\n\n" + deviation.deviation_markdown(res)
    (out / "deviation.md").write_text(md)
    print(md)
    print(f"wrote {out / 'deviation.json'} and {out / 'deviation.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
