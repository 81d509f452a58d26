"""L2: pull the weights toward where they were at the end of the previous bucket (the simplest regulariser).

The penalty ``(lam / 2) * sum_i (theta_i - theta*_i) ** 2`` is oEWC with the Fisher replaced by 1 (thesis section
2.2 names it as the starting point of regularisation methods). It is also the worked example of a new strategy in
the README: a bucket event, a loss term, and state that survives resume.
"""

from __future__ import annotations

from configs import OptionError, float_option
from lifelong.strategy import Strategy


class L2Strategy(Strategy):
    """Quadratic penalty toward the weights at the last bucket end, logged as ``loss/l2``.

    Args:
        lam: penalty weight (the loss term is ``lam / 2 * ||theta - theta*||^2``).
    """

    name = "l2"
    conflicts_with = frozenset({"multitask", "packnet"})

    def __init__(self, *, lam: float = 1.0) -> None:
        self.lam, self.anchor = float_option(self.name, "lam", lam), None
        if not self.lam >= 0:
            raise OptionError("lam", f"l2: lam must be >= 0, got {lam}")

    def on_bucket_end(self, trainer, learner, bucket_index, bucket):
        self.anchor = [p.detach().clone() for p in learner.parameters()]

    def loss_terms(self, learner, batch):
        if self.anchor is None:
            return {}
        dist = sum(((p - a.to(p.device)) ** 2).sum() for p, a in zip(learner.parameters(), self.anchor))
        return {"l2": 0.5 * self.lam * dist}

    def state_dict(self):
        return {"anchor": None if self.anchor is None else [a.cpu() for a in self.anchor]}

    def load_state_dict(self, state_dict):
        self.anchor = state_dict["anchor"]
