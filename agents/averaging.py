"""An exponential moving average of a policy's weights over PPO's updates (``[train] policy_ema``).

PPO's own policy moves on every update, and on the brake task its deterministic IAE moves with it:
between two evaluations 50 k steps apart a run's validation gain share has swung by 0.3-0.4
(docs/training.md, round 11).  Averaging the weights over recent updates (Polyak averaging, as DQN/SAC
target networks and stochastic weight averaging do) keeps what the updates agree on and smooths the
update noise; the average is what is judged and shipped, the raw policy is what keeps learning.

The decay per update ramps up as in TensorFlow's ``ExponentialMovingAverage(num_updates=...)``:
``d_t = min(decay, (1 + t) / (10 + t))``, so the random initialisation does not linger in the
average of a short run.
"""
from __future__ import annotations

from contextlib import contextmanager, nullcontext
from typing import Any, ContextManager, Iterator


class PolicyAverage:
    """EMA of ``module``'s floating-point state (parameters and float buffers), updated by ``sync``."""

    def __init__(self, module: Any, decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"policy_ema must be in (0, 1) (0 turns it off), got {decay!r}")
        self.decay = float(decay)
        self.avg = {k: v.detach().clone() for k, v in module.state_dict().items() if v.is_floating_point()}
        self.updates = 0  # averaging steps taken
        self._seen = 0  # the algorithm's update counter at the last step (SB3's ``_n_updates``)

    def rate(self) -> float:
        """The decay of the next averaging step."""
        return min(self.decay, (1.0 + self.updates) / (10.0 + self.updates))

    def update(self, module: Any) -> None:
        """One averaging step: avg <- d avg + (1 - d) weights."""
        import torch

        d = self.rate()
        sd = module.state_dict()
        with torch.no_grad():
            for k, a in self.avg.items():
                a.mul_(d).add_(sd[k].detach(), alpha=1.0 - d)
        self.updates += 1

    def sync(self, model: Any) -> None:
        """Average in ``model.policy`` if ``model`` has trained since the last call (one step per PPO update)."""
        n = int(getattr(model, "_n_updates", 0))
        if n > self._seen:
            self._seen = n
            self.update(model.policy)

    @contextmanager
    def applied(self, module: Any) -> Iterator[Any]:
        """``module`` with the averaged weights inside the block, its own weights back after it."""
        own = {k: v.detach().clone() for k, v in module.state_dict().items() if k in self.avg}
        module.load_state_dict(self.avg, strict=False)
        try:
            yield module
        finally:
            module.load_state_dict(own, strict=False)


def averaged(average: PolicyAverage | None, module: Any) -> ContextManager[Any]:
    """``average.applied(module)``, or ``module`` as it is when there is no average (``policy_ema = 0``)."""
    return nullcontext(module) if average is None else average.applied(module)


def average_callback(avg: PolicyAverage):
    """An SB3 callback that averages the policy in at the start of every rollout after an update."""
    from stable_baselines3.common.callbacks import BaseCallback

    class _Average(BaseCallback):
        def _on_rollout_start(self) -> None:  # PPO's train() ran between the last rollout and this one
            avg.sync(self.model)

        def _on_step(self) -> bool:
            return True

    return _Average()
