"""torchrl ``DQNLoss`` as a reference for ``DQNHead``'s hand-written masked double-DQN loss.

A test oracle (moved out of ``rldc/learners/dqn.py``): ``tests/test_dqn.py`` and
``benchmarks/bench_dqn.py`` compare the head's loss with it.
"""

from __future__ import annotations

import copy
import warnings
from typing import Any

import torch

from rldc.learners.dqn import DQNHead


def torchrl_reference_loss(head: DQNHead) -> Any:
    """torchrl ``DQNLoss`` computing the same masked double-DQN loss as ``head`` (reference).

    Returns ``loss_fn(batch) -> scalar loss`` for a replay batch dict. It copies the head's
    current online and target weights (later changes to the head are not seen). Requires
    ``huber_delta == 1`` (torchrl only offers ``smooth_l1``) and ``double=True``. The mask enters
    through ``QValueActor(action_mask_key=...)``; a next state without any valid action is marked
    terminated. Only one-slot transitions (discount gamma or 0) are expressible. Used by
    ``benchmarks/bench_dqn.py`` and the tests, not by the head.
    """
    from tensordict.nn import TensorDictModule
    from torchrl.modules import QValueActor
    from torchrl.objectives import DQNLoss, ValueEstimators

    if head.cfg.huber_delta != 1.0 or not head.cfg.double:
        raise ValueError("torchrl_reference_loss needs huber_delta == 1 and double == True")
    net = copy.deepcopy(head.net)
    actor = QValueActor(
        TensorDictModule(net, in_keys=["obs"], out_keys=["action_value"]),
        in_keys=["obs"],
        action_space="categorical",
        action_mask_key="action_mask",
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "no target network updater" notice
        loss = DQNLoss(
            actor,
            loss_function="smooth_l1",
            delay_value=True,
            double_dqn=True,
            action_space="categorical",
        )
    loss.make_value_estimator(ValueEstimators.TD0, gamma=head.cfg.sigma)
    _copy_target(loss, head)
    scale = head.reward_scale

    def loss_fn(b: dict[str, torch.Tensor]) -> torch.Tensor:
        td = torchrl_batch(b, scale)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            return loss(td)["loss"]

    loss_fn.module = loss  # type: ignore[attr-defined]
    return loss_fn


def torchrl_batch(b: dict[str, torch.Tensor], reward_scale: float = 1.0) -> Any:
    """A head's replay batch as the TensorDict a torchrl DQNLoss reads: rewards times
    ``reward_scale``; done where the discount is 0 or no next action is valid."""
    from tensordict import TensorDict

    n = b["obs"].shape[0]
    term = ((b["discount"] == 0) | ~b["next_mask"].any(1)).unsqueeze(1)
    return TensorDict(
        {
            "obs": b["obs"],
            "action": b["action"],
            "action_mask": torch.ones_like(b["next_mask"]),
            "next": {
                "obs": b["next_obs"],
                "action_mask": b["next_mask"],
                "reward": (b["reward"] * reward_scale).unsqueeze(1),
                "done": term,
                "terminated": term,
            },
        },
        batch_size=[n],
    )


def _copy_target(loss: Any, head: DQNHead) -> None:
    """Copy the head's target weights into a torchrl loss' target params (matched by order)."""
    tgt = list(head.target.state_dict().values())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "no target network updater" notice
        params = list(loss.target_value_network_params.flatten_keys(".").values())
    if len(params) != len(tgt):
        raise RuntimeError("unexpected torchrl target parameter layout")
    with torch.no_grad():
        for p, t in zip(params, tgt):
            p.data.copy_(t)
