"""Online Elastic Weight Consolidation (oEWC; Schwarz et al. 2018, "Progress & Compress"), thesis section 2.5.3.

EWC (Kirkpatrick et al. 2017) penalises moving the weights that mattered for earlier tasks, weighting each weight by
the diagonal of the Fisher information. The online variant bounds memory with a single penalty: one running Fisher
and one anchor, whatever the number of tasks.

After every bucket (a task on CW10/CW20; a bucket of the blurry BB10 stream, the thesis' "regular training
intervals"):

* the **empirical Fisher** of the learner on that bucket's data is computed from per-sample gradients of the
  behavioural-cloning loss (``torch.func``: ``functional_call`` + ``vmap(grad)``), ``F_b = mean_n g_n ** 2``, not
  the square of a batch-mean gradient;
* it is folded into the running Fisher, ``F <- gamma * F + F_b`` (online decay ``gamma``, 1 by default), never
  replaced by it;
* the anchor moves to the current weights, ``theta* <- theta``.

While training every later bucket the loss gets ``(lam / 2) * sum_i F_i (theta_i - theta*_i) ** 2`` (logged as
``loss/ewc``), with the thesis' tuned Fisher multiplier ``lam = 1e2`` (``--ewc-lambda`` sets it).

Both tensors are the learner's size and live in this callback's ``state_dict`` (so in every checkpoint): a resumed
run continues with exactly the Fisher and anchor of the uninterrupted one.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import lightning.pytorch as pl
import torch
from tensordict import TensorDict
from torch.func import functional_call, grad, vmap

from configs import OptionError, float_option, int_option
from configs.keys import ACTION, OBS, TASK
from lifelong.data import derive_seed
from lifelong.learner import Learner
from lifelong.strategy import Strategy
from lifelong.stream import StreamBucket


def empirical_fisher(learner: Learner, data: TensorDict, *, chunk_size: int = 16) -> dict[str, torch.Tensor]:
    """Diagonal empirical Fisher ``mean_n (d loss_n / d theta) ** 2`` of the learner's BC loss on ``data``.

    ``loss_n`` is the per-sample behavioural-cloning loss (mean squared error over action dimensions, targets
    clipped as in :meth:`Learner.bc_loss`); each sample's gradient is computed on its own with ``vmap(grad)``.

    Args:
        learner: the policy (all its parameters live in ``learner.net``).
        data: steps with :data:`OBS`, :data:`ACTION` and :data:`TASK`.
        chunk_size: samples per vectorised chunk (memory: ``chunk_size`` copies of the gradient).

    Returns:
        ``{parameter name (as in learner.named_parameters()): Fisher diagonal}``, on the learner's device.

    Examples:
        >>> learner = Learner(num_tasks=1, obs_dim=2, action_dim=1, layers=0)
        >>> data = TensorDict({OBS: torch.ones(3, 2), ACTION: torch.zeros(3, 1),
        ...                    TASK: torch.zeros(3, dtype=torch.long)}, batch_size=[3])
        >>> sorted(empirical_fisher(learner, data))
        ['net.0.bias', 'net.0.weight']
    """
    n = data.shape[0]
    if n < 1:
        raise ValueError("the Fisher needs at least one sample")
    names = [name for name, p in learner.named_parameters() if p.requires_grad]
    if not all(name.startswith("net.") for name in names):
        raise ValueError(f"expected every trainable parameter inside learner.net, got {names}")
    device = learner.obs_mean.device
    params = {name[len("net."):]: p.detach() for name, p in learner.named_parameters() if p.requires_grad}
    clip = bool(learner.hparams.clip_actions)

    def sample_loss(p: dict[str, torch.Tensor], x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        out = functional_call(learner.net, p, (x.unsqueeze(0),))
        return ((out.squeeze(0) - y) ** 2).mean()

    per_sample_grads = vmap(grad(sample_loss), in_dims=(None, 0, 0))
    total = {k: torch.zeros_like(v) for k, v in params.items()}
    with torch.no_grad():
        for start in range(0, n, chunk_size):
            part = data[start : min(n, start + chunk_size)]
            obs = part[OBS].to(device=device, dtype=torch.float32)
            x = learner.inputs(obs, part[TASK].to(device))
            y = part[ACTION].to(device=device, dtype=torch.float32)
            if clip:
                y = y.clamp(-1.0, 1.0)
            with torch.enable_grad():
                grads = per_sample_grads(params, x, y)
            for k, g in grads.items():
                total[k] += (g.detach() ** 2).sum(0)
    return {f"net.{k}": v / n for k, v in total.items()}


class EWCStrategy(Strategy):
    """Online EWC: one running diagonal Fisher and one anchor, updated at every bucket end.

    Args:
        lam: the Fisher multiplier (thesis: 1e2, tuned over 1e-2..1e6); the penalty is ``lam / 2 * sum F d**2``.
        gamma: online decay of the running Fisher (``F <- gamma * F + F_new``); 1 keeps every bucket's Fisher.
        chunk_size: samples per vectorised per-sample-gradient chunk (memory only; the Fisher does not change).
        max_samples: cap on the steps of a bucket used for its Fisher, drawn uniformly without replacement from a
            generator seeded by the bucket index (None: all of them). A size: per-sample gradients of the full
            MLP cost about 5 ms a step on one CPU core, so the ``small`` preset uses 2,048 steps per bucket.

    Examples:
        >>> EWCStrategy(lam=10.0).lam
        10.0
    """

    name = "ewc"
    conflicts_with = frozenset({"multitask", "packnet"})  # see callbacks/packnet.py for why packnet

    def __init__(self, *, lam: float = 100.0, gamma: float = 1.0, chunk_size: int = 16,
                 max_samples: int | None = None) -> None:
        lam, gamma = float_option(self.name, "lam", lam), float_option(self.name, "gamma", gamma)
        if not (math.isfinite(lam) and lam >= 0):
            raise OptionError("lam", f"ewc: lam must be a finite number >= 0, got {lam}")
        if not 0.0 <= gamma <= 1.0:
            raise OptionError("gamma", f"ewc: gamma must be in [0, 1], got {gamma}")
        self.lam, self.gamma = lam, gamma
        self.chunk_size = int_option(self.name, "chunk_size", chunk_size, low=1)
        self.max_samples = None if max_samples is None else int_option(self.name, "max_samples", max_samples, low=1)
        self.fisher: dict[str, torch.Tensor] | None = None
        self.anchor: dict[str, torch.Tensor] | None = None
        self.buckets_folded = 0

    # -- events -----------------------------------------------------------------------------------------------
    def on_bucket_end(self, trainer: pl.Trainer, learner: Learner, bucket_index: int, bucket: StreamBucket) -> None:
        """Fold this bucket's Fisher into the running Fisher and move the anchor to the current weights."""
        if bucket_index < self.buckets_folded:
            return  # already folded (cannot happen with the dispatcher's bookkeeping; kept for safety)
        data = trainer.datamodule.bucket_data(bucket_index).select(OBS, ACTION, TASK)
        if self.max_samples is not None and data.shape[0] > self.max_samples:
            g = torch.Generator().manual_seed(derive_seed("ewc-fisher", bucket_index))
            data = data[torch.randperm(data.shape[0], generator=g)[: self.max_samples]]
        new = empirical_fisher(learner, data, chunk_size=self.chunk_size)
        if self.fisher is None:
            self.fisher = new
        else:
            self.fisher = {k: self.gamma * self.fisher[k].to(new[k].device) + new[k] for k in new}
        self.anchor = {k: p.detach().clone() for k, p in learner.named_parameters() if k in new}
        self.buckets_folded = bucket_index + 1
        if trainer.is_global_zero:
            total = sum(float(v.sum()) for v in self.fisher.values())
            print(f"[ewc] bucket {bucket_index + 1}: Fisher folded (sum of the running Fisher {total:.4g})", flush=True)

    # -- the penalty ------------------------------------------------------------------------------------------
    def loss_terms(self, learner: Learner, batch: TensorDict) -> dict[str, torch.Tensor]:
        """``{"ewc": lam / 2 * sum F (theta - theta*) ** 2}`` once a bucket has ended; nothing before."""
        if self.fisher is None:
            return {}
        params = dict(learner.named_parameters())
        self._to_device(params[next(iter(self.fisher))].device)
        penalty = sum((f * (params[k] - self.anchor[k]) ** 2).sum() for k, f in self.fisher.items())
        return {"ewc": 0.5 * self.lam * penalty}

    def _to_device(self, device: torch.device) -> None:
        first = next(iter(self.fisher.values()))
        if first.device != device:
            self.fisher = {k: v.to(device) for k, v in self.fisher.items()}
            self.anchor = {k: v.to(device) for k, v in self.anchor.items()}

    # -- state --------------------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        def cpu(d):
            return (None if d is None else {k: v.detach().cpu() for k, v in d.items()})
        return {"fisher": cpu(self.fisher), "anchor": cpu(self.anchor), "buckets_folded": self.buckets_folded,
                "lam": self.lam, "gamma": self.gamma}

    def load_state_dict(self, state_dict: Mapping[str, Any]) -> None:
        self.fisher = state_dict["fisher"]
        self.anchor = state_dict["anchor"]
        self.buckets_folded = int(state_dict["buckets_folded"])
