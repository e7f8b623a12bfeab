"""A toy two-agent cooperative game with the key layout of ``RLDCTorchEnv`` (two groups, one
factored masked decision each, a team reward, a global state), whose best joint policy is known.

Each of B environments plays T slots; every slot the leader picks x in {0, 1, 2} and the follower
y in {0, 1, 2}, y = 2 masked (its payoff would be the largest), and both earn ``PAYOFF[x, y]``.
y = 1 is dominant and x = 1 is the best reply to it: the best joint action is (1, 1), worth 5.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.data import Binary, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

PAYOFF = torch.tensor([[0.0, 1.0, 9.0], [1.0, 5.0, 9.0], [0.0, 2.0, 9.0]])
BEST = (1, 1)
DECISION = {"leader": "x", "follower": "y"}
MASK = {"leader": torch.tensor([True, True, True]), "follower": torch.tensor([True, True, False])}


class ToyGame(EnvBase):
    batch_locked = True

    def __init__(self, B: int = 16, T: int = 2) -> None:
        super().__init__(batch_size=torch.Size([B]))
        self.T, self.t = T, 0
        self.n_agents = {"leader": 1, "follower": 1}
        self.group_map = {"leader": ["leader_0"], "follower": ["follower_0"]}
        obs, act, rew, done = {}, {}, {}, {}
        for g, d in DECISION.items():
            s = (B, 1)
            obs[g] = Composite(observation=Unbounded(shape=(*s, 2)),
                               **{d: Composite(action_mask=Binary(n=3, shape=(*s, 3),
                                                                  dtype=torch.bool), shape=s)},
                               shape=s)  # fmt: skip
            act[g] = Composite({d: Composite(action=Categorical(3, shape=s), shape=s)}, shape=s)
            rew[g] = Composite(reward=Unbounded(shape=(*s, 1)), shape=s)
            flags = ("done", "terminated", "truncated")
            done[g] = Composite({k: Categorical(2, shape=(*s, 1), dtype=torch.bool)
                                 for k in flags}, shape=s)  # fmt: skip
        self.observation_spec = Composite(**obs, state=Unbounded(shape=(B, 2)), shape=(B,))
        self.action_spec = Composite(**act, shape=(B,))
        self.reward_spec = Composite(**rew, shape=(B,))
        self.done_spec = Composite(**done, **{k: Categorical(2, shape=(B, 1), dtype=torch.bool)
                                              for k in ("done", "terminated", "truncated")},
                                   shape=(B,))  # fmt: skip

    def _out(self, reward: torch.Tensor | None) -> TensorDict:
        B = self.batch_size[0]
        end = torch.full((B, 1), self.t >= self.T)
        phase = torch.tensor([self.t / self.T, 1.0]).expand(B, 2)
        td = {"state": phase.clone(), "done": end, "truncated": end.clone(),
              "terminated": torch.zeros_like(end)}  # fmt: skip
        for g, d in DECISION.items():
            spec = self.full_action_spec[g, d, "action"]
            mask = MASK[g].expand(B, 1, 3).clone()
            spec.update_mask(mask)
            sub = {"observation": phase[:, None].clone(), d: {"action_mask": mask},
                   "done": end[:, None].clone(), "truncated": end[:, None].clone(),
                   "terminated": torch.zeros(B, 1, 1, dtype=torch.bool)}  # fmt: skip
            if reward is not None:
                sub["reward"] = reward[:, None, None].clone()
            td[g] = TensorDict(sub, batch_size=(B, 1))
        return TensorDict(td, batch_size=(B,))

    def _reset(self, td=None, **kw) -> TensorDict:
        self.t = 0
        return self._out(None)

    def _step(self, td) -> TensorDict:
        x = td["leader", "x", "action"][:, 0]
        y = td["follower", "y", "action"][:, 0]
        if bool((y == 2).any()):
            raise ValueError("the masked action y = 2 was played")
        self.t += 1
        return self._out(PAYOFF[x, y])

    def _set_seed(self, seed):
        torch.manual_seed(seed)


def greedy_joint(nets: dict) -> tuple[int, int]:
    """The heads' masked argmax on the game's (constant-phase) observation at t = 0."""
    out = []
    for g, d in DECISION.items():
        score = nets[g, d](torch.tensor([[[0.0, 1.0]]]))[0, 0]
        out.append(int(score.masked_fill(~MASK[g], -torch.inf).argmax()))
    return tuple(out)  # type: ignore[return-value]


# ------------------------------------------------------------------ run-system helpers
REPO = Path(__file__).resolve().parent.parent
CRASH = str(REPO / "tests" / "crash_train.py")  # rldc-train killed after episode N


def rldc_train(args: list[str]) -> int:
    """``rldc-train <args>`` in this process; its exit status."""
    from rldc.cli.train import main

    saved = sys.argv
    sys.argv = ["rldc-train", *args]
    try:
        main()
    except SystemExit as e:
        return int(e.code or 0)
    finally:
        sys.argv = saved
    return 0


def subprocess_env() -> dict[str, str]:
    return {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
    }


def same_metrics(a: Path, b: Path) -> bool:
    """metrics.csv of two runs hold the same (step, tag, value) rows, walls aside."""

    def rows(run: Path) -> list[tuple[str, ...]]:
        lines = (run / "metrics.csv").read_text().splitlines()[1:]
        timed = ("charts/sps", "charts/collect_s", "charts/update_s")
        return [tuple(r[:3]) for r in (ln.split(",") for ln in lines) if r[1] not in timed]

    return rows(a) == rows(b)
