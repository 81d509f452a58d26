"""The LightningModule that trains the memory Transformer by imitation, with or without AttentionTuner.

``loss = L_IL + lam * L_memory`` (thesis chapter 3, Algorithm "AttentionTuner"): the negative log-likelihood of the
expert's actions over real steps, plus the binary cross-entropy between the captured attention head(s) and the expert
matrix E built from the memory dependency pairs. The vanilla Transformer is the same module with ``lam = 0``: the
same model, the same forward pass and capture, the memory BCE still computed and logged (detached) so the two
methods' curves can be compared, but it adds nothing to the gradient.

Batches are the padded TensorDicts of :meth:`memory.data.reader.DemoDataset.collate` (each padded to its own longest
episode). Logged: ``loss/il``, ``loss/memory`` (unscaled BCE), ``loss/total``, ``train/acc`` (``_step`` values every
``log_every_n_steps`` steps, ``_epoch`` means at each epoch's end), and on the held-out
split ``val/acc``, ``val/acc_memory`` (accuracy at the steps q that recall something, the decisions the task is
about) and ``val/loss_il``.

Examples:
    >>> module = MemoryImitation(model={"kind": "minigrid", "num_actions": 7, "d_model": 32, "n_layers": 1,
    ...                                 "n_heads": 2, "d_ff": 64, "max_steps": 64})  # doctest: +SKIP
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import lightning.pytorch as pl
import torch
from tensordict import TensorDict
from torch import Tensor

from configs.keys import (
    ACTION,
    ANNOTATED,
    LENGTH,
    OBS,
    PAIR_COUNT,
    PAIRS,
    RECALL_TOKENS,
)
from memory.attention import AttentionCapture
from memory.loss import AttentionTunerConfig, attention_tuner_loss, imitation_loss
from memory.model import MemoryTransformer, build_model
from memory.tokens import step_mask

_TRAIN_TERMS = ("total", "il", "memory", "acc")
_TRAIN_NAMES = ("loss/total", "loss/il", "loss/memory", "train/acc")


def batch_pairs(batch: TensorDict) -> list[Tensor]:
    """The per-trajectory ``[k, 2]`` pairs of a collated batch (padding rows dropped)."""
    pairs, counts = batch[PAIRS], batch[PAIR_COUNT]
    return [pairs[b, : int(counts[b])] for b in range(len(counts))]


def memory_step_mask(batch: TensorDict, max_len: int) -> Tensor:
    """Bool ``[B, T]``: True at the steps q that are the recall end of some pair."""
    mask = torch.zeros(len(batch[LENGTH]), max_len, dtype=torch.bool, device=batch[LENGTH].device)
    for b, pairs in enumerate(batch_pairs(batch)):
        if len(pairs):
            mask[b, pairs[:, 1]] = True
    return mask


LR_SCHEDULES = ("constant", "cosine")


def cosine_factor(step: int, total: int) -> float:
    """The cosine schedule's learning-rate factor at optimiser step ``step`` of ``total``: 1 at 0, 0 at ``total``.

    Examples:
        >>> cosine_factor(0, 100), cosine_factor(50, 100), cosine_factor(100, 100)
        (1.0, 0.5, 0.0)
    """
    return 0.5 * (1.0 + math.cos(math.pi * min(step, total) / total))


def build_policy(spec: Mapping[str, Any]) -> MemoryTransformer:
    """The model from its spec ``{"kind", "num_actions", **sizes}`` (what rollout workers rebuild)."""
    spec = dict(spec)
    return build_model(spec.pop("kind"), num_actions=spec.pop("num_actions"), **spec)


class MemoryImitation(pl.LightningModule):
    """Behavioural cloning of a :class:`memory.model.MemoryTransformer`, plus the AttentionTuner memory loss.

    Args:
        model: the model spec, ``{"kind": "minigrid" | "nature", "num_actions", "d_model", "n_layers", "n_heads",
            "d_ff", "dropout", "max_steps"}`` and optionally ``"obs_shape"`` (see :func:`memory.model.build_model`).
        tuner: :class:`memory.loss.AttentionTunerConfig` fields (``lam`` 10 for AttentionTuner, 0 for vanilla).
        lr, betas, eps, weight_decay: Adam (thesis: 1e-4, (0.9, 0.999), 1e-8, 0).
    """

    def __init__(
        self,
        *,
        model: Mapping[str, Any],
        tuner: Mapping[str, Any] | None = None,
        lr: float = 1e-4,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
        weight_decay: float = 0.0,
        lr_schedule: str = "constant",
    ) -> None:
        super().__init__()
        if lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"lr_schedule {lr_schedule!r} is not one of {', '.join(LR_SCHEDULES)}")
        self.save_hyperparameters()
        self.model_spec = dict(model)
        self.model = build_policy(self.model_spec)
        self.tuner = AttentionTunerConfig(**dict(tuner or {}))
        self.heads = self.tuner.capture_heads(n_layers=self.model.n_layers, n_heads=self.model.n_heads)
        self._epoch_sum: Tensor | None = None  # running sums of the training terms this epoch (see training_step)
        self._epoch_count = 0

    def forward(self, batch: TensorDict) -> Tensor:
        return self.model(batch[OBS], batch[ACTION], batch[LENGTH])

    def losses(self, batch: TensorDict) -> dict[str, Tensor]:
        """The loss terms and accuracies of one batch (shared by training and validation)."""
        lengths = batch[LENGTH]
        with AttentionCapture(self.model, self.heads) as capture:
            logits = self(batch)
        il = imitation_loss(logits, batch[ACTION], lengths)
        max_len = logits.shape[1]
        annotated = batch[ANNOTATED]
        if bool(annotated.any()):
            pairs = batch_pairs(batch)
            recall = batch.get(RECALL_TOKENS, None)
            expert = self.tuner.expert_targets(pairs, lengths.cpu(), max_len, n_heads=self.model.n_heads,
                                               recall_tokens=recall.cpu() if recall is not None else None)
            if isinstance(expert, dict):
                expert = {k: v.to(self.device) for k, v in expert.items()}
            else:
                expert = expert.to(self.device)
            memory = attention_tuner_loss(
                capture.maps,
                expert,
                self.tuner.valid(lengths, max_len),
                normalise=self.tuner.normalise,
                lengths=lengths,
                annotated=annotated,
            )
        else:
            memory = logits.new_zeros(())
        if not self.tuner.enabled:
            memory = memory.detach()  # vanilla: logged for comparison, never trained on
        total = il + self.tuner.lam * memory
        real = step_mask(lengths, max_len)
        correct = (logits.argmax(-1) == batch[ACTION]) & real
        recall = memory_step_mask(batch, max_len) & real
        return {
            "total": total,
            "il": il,
            "memory": memory,
            "acc": correct.sum() / real.sum(),
            "acc_memory": (correct & recall).sum() / recall.sum().clamp_min(1),
            "has_memory_steps": recall.any(),
        }

    def training_step(self, batch: TensorDict, batch_idx: int) -> Tensor:
        out = self.losses(batch)
        b = len(batch[LENGTH])
        values = torch.stack([out[k].detach() for k in _TRAIN_TERMS])
        # Per-step ``self.log`` (4 metrics, step and epoch reductions) cost about as much as the backward pass of the
        # small preset's model on the CPU (measured on the lifelong side too): the epoch means are accumulated here in
        # one tensor and logged once per epoch, the step values go straight to the loggers on Lightning's cadence.
        self._epoch_sum = values * b + (self._epoch_sum if self._epoch_sum is not None else 0.0)
        self._epoch_count += b
        trainer = self._trainer
        if trainer is not None and trainer.loggers and (self.global_step + 1) % max(trainer.log_every_n_steps, 1) == 0:
            logs = {f"{name}_step": float(v) for name, v in zip(_TRAIN_NAMES, values.tolist())}
            logs["epoch"] = float(self.current_epoch)
            for logger in trainer.loggers:
                logger.log_metrics(logs, step=self.global_step)
        return out["total"]

    def on_train_epoch_start(self) -> None:
        self._epoch_sum, self._epoch_count = None, 0

    def on_train_epoch_end(self) -> None:
        if self._epoch_sum is not None and self._epoch_count:
            means = (self._epoch_sum / self._epoch_count).tolist()
            self.log_dict({f"{name}_epoch": v for name, v in zip(_TRAIN_NAMES, means)}, on_step=False, on_epoch=True)
        self._epoch_sum, self._epoch_count = None, 0

    def validation_step(self, batch: TensorDict, batch_idx: int) -> None:
        out = self.losses(batch)
        b = len(batch[LENGTH])
        self.log_dict(
            {"val/loss_il": out["il"], "val/acc": out["acc"], "val/acc_memory": out["acc_memory"]},
            on_step=False,
            on_epoch=True,
            batch_size=b,
        )
        # The memory loss is measured on annotated trajectories only (weighted by their number), so a held-out set
        # with no pairs (a small --annotated-fraction) logs no val/loss_memory rather than a perfect 0.
        annotated = int(batch[ANNOTATED].sum())
        if annotated:
            self.log("val/loss_memory", out["memory"], on_step=False, on_epoch=True, batch_size=annotated)

    def configure_optimizers(self) -> torch.optim.Optimizer | dict[str, Any]:
        hp = self.hparams
        kwargs: dict[str, Any] = {}
        # fused Adam is several times faster per step on the CPU here (CONVENTIONS, speed habits); Lightning
        # refuses to clip the gradients of a fused optimiser under mixed precision, so that case uses foreach
        trainer = self._trainer
        clipped_mixed = trainer is not None and bool(trainer.gradient_clip_val) and "mixed" in str(trainer.precision)
        if self.device.type in ("cpu", "cuda"):
            kwargs["fused" if not clipped_mixed else "foreach"] = True
        opt = torch.optim.Adam(
            self.parameters(), lr=hp.lr, betas=tuple(hp.betas), eps=hp.eps, weight_decay=hp.weight_decay, **kwargs
        )
        if hp.lr_schedule == "constant":
            return opt
        total = max(1, int(self.trainer.estimated_stepping_batches))
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda step: cosine_factor(step, total))
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}

    @torch.no_grad()
    def attention_maps(self, batch: TensorDict) -> dict[tuple[int, int], Tensor]:
        """Every head's attention on a batch, in eval mode (for the plots)."""
        was_training = self.training
        self.eval()
        try:
            with AttentionCapture(self.model, "all") as capture:
                self(batch)
            return {k: v.detach().cpu() for k, v in capture.maps.items()}
        finally:
            self.train(was_training)


__all__ = ["MemoryImitation", "batch_pairs", "build_policy", "memory_step_mask"]
