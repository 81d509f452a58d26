"""PackNet (Mallya & Lazebnik 2018): iterative pruning, retraining and freezing, thesis section 2.5.3.

Every bucket of the stream gets a slot ``s = bucket_index + 1`` of the network's weights (the weight matrices of
``learner.net``; ``owner == 0`` marks a weight still free). A bucket is trained in two phases:

1. **train** (the bucket's own epochs): only free weights learn; the weights of earlier slots are frozen;
2. **prune, then retrain** (``retrain_epochs``, added to the bucket by :meth:`PackNetStrategy.adapt_stream`):
   per layer, the ``1 - prune`` fraction of the free weights with the largest magnitude joins slot ``s``; the
   other ``prune`` fraction (75% in the thesis) is set to zero and held there, free for later buckets; then only
   slot ``s``'s weights retrain (thesis: 125 epochs). At the bucket end slot ``s`` is frozen for good.

Biases are trained in the first bucket only (thesis appendix A.1). Freezing is done three ways at once, so that no
frozen weight ever moves: the gradients of frozen weights are zeroed in Lightning's ``on_before_optimizer_step``;
their Adam moments are zeroed whenever the phase changes (a zero first moment with a zero gradient makes Adam's
update exactly zero); and after every optimizer step the frozen entries are written back from a copy (Adam's weight
decay, when configured, would otherwise move them even with a zero gradient).

Evaluation, as in the thesis: on hard-boundary streams each task is rolled out with its own mask, the weights of
the slots up to the one that last trained it (``eval_context``). CW20's second pass is ten new tasks, twenty slots
in all, evaluated with N = 20 as in the thesis: the second visit of a task trains new free weights on top of all
frozen ones, and the success matrix gets one column per stream position (``eval_columns``, e.g. ``hammer-v3`` and
``hammer-v3#2``), each rolled out with its own slot's mask, so forgetting and average success run over 20 tasks.
A position not trained yet is rolled out with the current (last fixed) weights. On BB10 (blurry boundaries) pruning
happens at every bucket end and all tasks are evaluated with the last fixed set of weights (at a bucket end the network
holds exactly that: free weights are zero).

Capacity: slot ``s`` takes a quarter of what is free, so a layer of ``n`` weights has about ``n * 0.75 ** (s-1)``
free weights for slot ``s``. A stream with more buckets than some layer can give a weight to is refused before
training starts (:func:`capacity_plan`), rather than training with nothing to train.

Composition: ``packnet`` conflicts with ``multitask`` (one bucket: nothing to isolate) and with the regularisers
``ewc`` and ``l2``. Their anchor holds the weights PackNet just pruned at zero, so their penalty pulls the free
capacity that PackNet releases for the next task back to zero (and EWC's Fisher of those zeroed weights is not
zero), fighting the very weights the next task must learn with; on the frozen weights they do nothing at all.
Replay strategies (tdgr, dgr, cril) are allowed: they only change the data of the current bucket.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Iterator, Mapping
from typing import Any

import lightning.pytorch as pl
import torch

from configs import OptionError, float_option, int_option
from lifelong.learner import Learner
from lifelong.strategy import EvalColumn, Strategy, StreamDispatcher
from lifelong.stream import Stream, StreamBucket


def capacity_plan(numels: Mapping[str, int], slots: int, prune: float) -> list[dict[str, int]]:
    """Weights each slot keeps, per layer: slot ``s`` keeps ``free - floor(prune * free)`` of the free weights.

    Args:
        numels: weights per prunable layer.
        slots: slots the stream needs (its buckets).
        prune: fraction of the free weights released again after each slot's training.

    Returns:
        One ``{layer: weights kept}`` per slot, in order.

    Raises:
        ValueError: naming the layer and the first slot that would get no weight.

    Examples:
        >>> [p["w"] for p in capacity_plan({"w": 100}, 3, 0.75)]
        [25, 19, 14]
    """
    free = dict(numels)
    plan = []
    for s in range(1, slots + 1):
        keep = {}
        for name, n_free in free.items():
            k = n_free - math.floor(prune * n_free)
            if k < 1:
                raise ValueError(
                    f"packnet: layer {name} ({numels[name]} weights) has no free weight left for slot {s} of "
                    f"{slots} at prune {prune}: the stream needs more task slots than the network holds (use a "
                    f"wider network, a smaller prune fraction or a shorter stream)")
            keep[name] = k
        for name, k in keep.items():
            free[name] -= k
        plan.append(keep)
    return plan


class PackNetStrategy(Strategy):
    """Prune, retrain and freeze one slot of weights per bucket; evaluate each task with its own mask.

    Args:
        prune: fraction of the free weights pruned (released for later buckets) after each bucket (thesis 0.75).
        retrain_epochs: epochs of retraining after pruning, added to every bucket (thesis 125; set per preset).

    Examples:
        >>> PackNetStrategy(prune=0.75, retrain_epochs=125).retrain_epochs
        125
    """

    name = "packnet"
    conflicts_with = frozenset({"multitask", "ewc", "l2"})
    task_specific_eval = True  # per instance: False on blurry streams (set from the stream)

    def __init__(self, *, prune: float = 0.75, retrain_epochs: int = 125) -> None:
        self.prune = float_option(self.name, "prune", prune)
        if not 0.0 <= self.prune < 1.0:
            raise OptionError("prune", f"packnet: prune must be in [0, 1), got {prune}")
        self.retrain_epochs = int_option(self.name, "retrain_epochs", retrain_epochs, low=0)
        self.owner: dict[str, torch.Tensor] | None = None  # int16 per weight: 0 free, s owned by slot s
        self.pruned_buckets = 0  # buckets 0..pruned_buckets-1 have been pruned
        self.task_slot: dict[int, int] = {}  # hard boundaries: the slot that last trained each task
        self.num_slots: int | None = None
        self._stream: Stream | None = None
        self._phase: tuple[int, bool] | None = None  # (bucket, retraining) the masks below were built for
        self._masks: list[tuple[torch.nn.Parameter, torch.Tensor, torch.Tensor]] = []  # (param, trainable, fixed)

    # -- stream and setup ---------------------------------------------------------------------------------------
    def adapt_stream(self, stream: Stream) -> Stream:
        """Add ``retrain_epochs`` to every bucket; per-task masks at evaluation only with hard boundaries."""
        self.task_specific_eval = stream.hard_boundaries
        return stream.replace(buckets=[dataclasses.replace(b, epochs=b.epochs + self.retrain_epochs)
                                       for b in stream.buckets])

    @staticmethod
    def prunable(learner: Learner) -> dict[str, torch.nn.Parameter]:
        """The weight matrices of the learner (biases and other vectors are not pruned)."""
        return {k: p for k, p in learner.named_parameters() if p.dim() >= 2}

    def setup(self, trainer: pl.Trainer, pl_module: pl.LightningModule, stage: str) -> None:
        stream = StreamDispatcher.find(trainer).stream
        self._stream = stream
        self.task_specific_eval = stream.hard_boundaries
        self.num_slots = stream.num_buckets
        short = [b.index for b in stream.buckets if b.epochs <= self.retrain_epochs]
        if short:
            raise ValueError(f"packnet: buckets {short} have no training epochs before the {self.retrain_epochs} "
                             "retraining epochs (build the stream through PackNetStrategy.adapt_stream)")
        weights = self.prunable(pl_module)
        capacity_plan({k: p.numel() for k, p in weights.items()}, self.num_slots, self.prune)  # refuse early
        if self.owner is None:
            self.owner = {k: torch.zeros(p.shape, dtype=torch.int16) for k, p in weights.items()}
        if set(self.owner) != set(weights) or any(self.owner[k].shape != p.shape for k, p in weights.items()):
            raise ValueError("packnet: the saved masks do not match the learner's weights")

    # -- phases -------------------------------------------------------------------------------------------------
    def _ensure_phase(self, trainer: pl.Trainer, learner: Learner) -> None:
        b, e = self.position(trainer)
        retrain = self.retrain_epochs > 0 and e >= self._stream.buckets[b].epochs - self.retrain_epochs
        if (b, retrain) == self._phase:
            return
        if retrain and self.pruned_buckets <= b:
            self._prune(learner, b)
        self._set_phase(trainer, learner, b, retrain)

    @torch.no_grad()
    def _prune(self, learner: Learner, bucket_index: int) -> None:
        slot = bucket_index + 1
        for name, p in self.prunable(learner).items():
            own = self.owner[name].view(-1)
            free_idx = (own == 0).nonzero().squeeze(1)
            n_free = free_idx.numel()
            keep = n_free - math.floor(self.prune * n_free)
            if n_free == 0 or keep < 1:
                raise RuntimeError(f"packnet: layer {name} has no free weight left for slot {slot} (bucket "
                                   f"{bucket_index + 1}): capacity exhausted")
            mag = p.detach().reshape(-1).abs().cpu()[free_idx]
            order = torch.sort(mag, descending=True, stable=True).indices[:keep]
            own[free_idx[order]] = slot
            p.masked_fill_((self.owner[name] == 0).to(p.device), 0.0)  # pruned: zero, free for later slots
        self.pruned_buckets = bucket_index + 1

    @torch.no_grad()
    def _set_phase(self, trainer: pl.Trainer, learner: Learner, bucket_index: int, retrain: bool) -> None:
        slot = bucket_index + 1
        weights = self.prunable(learner)
        self._masks = []
        for name, p in learner.named_parameters():
            if name in weights:
                own = self.owner[name].to(p.device)
                trainable = own == slot if retrain else own == 0
            else:  # biases: the first bucket only
                trainable = torch.full(p.shape, bucket_index == 0, dtype=torch.bool, device=p.device)
            fixed = torch.where(trainable, torch.zeros_like(p), p.detach())
            self._masks.append((p, trainable, fixed))
        for opt in trainer.optimizers:
            for p, trainable, _ in self._masks:
                for key in ("exp_avg", "exp_avg_sq", "max_exp_avg_sq"):
                    moment = opt.state.get(p, {}).get(key)
                    if moment is not None:
                        moment.masked_fill_(~trainable, 0.0)
        self._phase = (bucket_index, retrain)

    # -- Lightning hooks: gradients and the optimizer step --------------------------------------------------------
    def on_train_epoch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._ensure_phase(trainer, pl_module)

    def on_train_batch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule, batch: Any,
                             batch_idx: int) -> None:
        self._ensure_phase(trainer, pl_module)

    def on_before_optimizer_step(self, trainer: pl.Trainer, pl_module: pl.LightningModule, optimizer) -> None:
        for p, trainable, _ in self._masks:
            if p.grad is not None:
                p.grad.mul_(trainable)

    @torch.no_grad()
    def on_train_batch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule, outputs: Any, batch: Any,
                           batch_idx: int) -> None:
        for p, trainable, fixed in self._masks:
            p.copy_(torch.where(trainable, p, fixed))

    # -- stream events ------------------------------------------------------------------------------------------
    def on_bucket_end(self, trainer: pl.Trainer, learner: Learner, bucket_index: int, bucket: StreamBucket) -> None:
        """Freeze the bucket's slot (pruning here if there were no retraining epochs)."""
        if self.pruned_buckets <= bucket_index:
            self._prune(learner, bucket_index)
        if self._stream is not None and self._stream.hard_boundaries:
            for task in bucket.tasks:
                self.task_slot[task] = bucket_index + 1
        self._phase = None
        if trainer.is_global_zero:
            used = sum(int((o > 0).sum()) for o in self.owner.values())
            total = sum(o.numel() for o in self.owner.values())
            print(f"[packnet] slot {bucket_index + 1}/{self.num_slots} frozen: {used}/{total} weights owned "
                  f"({100 * (1 - used / total):.1f}% free)", flush=True)

    @contextlib.contextmanager
    def eval_context(self, learner: Learner, task: int) -> Iterator[None]:
        """Roll ``task`` out with the weights of the slots up to the one that last trained it."""
        with self._slots_up_to(learner, self.task_slot.get(task)):
            yield

    def eval_columns(self, stream: Stream) -> list[EvalColumn] | None:
        """A column per stream position where a hard-boundary stream repeats tasks (CW20: N = 20), else None."""
        tasks = stream.bucket_tasks
        if tasks is None or len(set(tasks)) == len(tasks):
            return None
        seen: dict[int, int] = {}
        columns = []
        for position, task in enumerate(tasks):
            seen[task] = seen.get(task, 0) + 1
            name = stream.task_names[task] + ("" if seen[task] == 1 else f"#{seen[task]}")
            columns.append(EvalColumn(name=name, task=task, position=position))
        return columns

    @contextlib.contextmanager
    def eval_position_context(self, learner: Learner, task: int, position: int) -> Iterator[None]:
        """Roll the task of stream position ``position`` out with the slots up to that position's own slot."""
        with self._slots_up_to(learner, position + 1 if position < self.pruned_buckets else None):
            yield

    @contextlib.contextmanager
    def _slots_up_to(self, learner: Learner, slot: int | None) -> Iterator[None]:
        if slot is None or self.owner is None:
            yield  # not trained yet: the current (last fixed) weights
            return
        saved = []
        with torch.no_grad():
            for name, p in self.prunable(learner).items():
                saved.append((p, p.detach().clone()))
                own = self.owner[name].to(p.device)
                p.mul_((own >= 1) & (own <= slot))
        try:
            yield
        finally:
            with torch.no_grad():
                for p, value in saved:
                    p.copy_(value)

    # -- introspection and state ----------------------------------------------------------------------------------
    def slot_counts(self) -> dict[str, list[int]]:
        """Per layer, the weights owned by each slot ``1..num_slots`` (index 0: still free)."""
        n = self.num_slots or 0
        return {k: torch.bincount(o.view(-1).long(), minlength=n + 1).tolist() for k, o in self.owner.items()}

    def state_dict(self) -> dict[str, Any]:
        return {"owner": None if self.owner is None else {k: v.clone() for k, v in self.owner.items()},
                "pruned_buckets": self.pruned_buckets, "task_slot": {str(k): v for k, v in self.task_slot.items()},
                "prune": self.prune, "retrain_epochs": self.retrain_epochs}

    def load_state_dict(self, state_dict: Mapping[str, Any]) -> None:
        if (state_dict["prune"], state_dict["retrain_epochs"]) != (self.prune, self.retrain_epochs):
            raise ValueError(f"packnet: the checkpoint was trained with prune {state_dict['prune']} and "
                             f"{state_dict['retrain_epochs']} retraining epochs, this run has {self.prune} and "
                             f"{self.retrain_epochs}")
        self.owner = state_dict["owner"]
        self.pruned_buckets = int(state_dict["pruned_buckets"])
        self.task_slot = {int(k): int(v) for k, v in state_dict["task_slot"].items()}
        self._phase = None
