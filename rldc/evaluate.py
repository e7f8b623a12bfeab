"""``rldc-eval run=<run dir> [episodes=N]``: greedy evaluation of a saved policy."""

from __future__ import annotations

import sys

from rldc.checkpoint import CheckpointError
from rldc.config import ConfigError

USAGE = "usage: rldc-eval run=<run dir> [episodes=N]"


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    opts = {}
    for a in args:
        key, sep, value = a.partition("=")
        if not sep or key not in ("run", "episodes"):
            print(f"rldc-eval: unknown argument {a!r}\n{USAGE}", file=sys.stderr)
            return 2
        opts[key] = value
    if "run" not in opts:
        print(USAGE, file=sys.stderr)
        return 2
    episodes = None
    if "episodes" in opts:
        if not opts["episodes"].isdigit():
            print(
                f"rldc-eval: episodes={opts['episodes']!r}: must be an integer >= 0",
                file=sys.stderr,
            )
            return 2
        episodes = int(opts["episodes"])
    from rldc.experiment import evaluate_run

    try:
        res = evaluate_run(opts["run"], episodes)
    except (CheckpointError, ConfigError) as err:
        print(f"rldc-eval: {err}", file=sys.stderr)
        return 2
    print(
        f"eval E^effi {res['eval_ee_mean']:.2f} +- {res['eval_ee_ci95']:.2f} bit/J over "
        f"{res['eval_episodes']} episodes (checkpoint at episode {res['checkpoint_episode']})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
