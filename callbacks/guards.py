"""Callbacks every run uses: a reproducible seed per epoch and a stop on a non-finite loss."""

from __future__ import annotations

import random
from collections.abc import Callable
from typing import Any

import lightning.pytorch as pl
import numpy as np
import torch


class NonFiniteLossError(RuntimeError):
    """The training loss became NaN or infinite."""


class EpochSeed(pl.Callback):
    """Reseed torch, numpy and random at the start of every training epoch from ``(seed, epoch)``.

    A run resumed from the checkpoint of epoch ``e`` then draws exactly the random numbers (shuffling, dropout,
    noise) that the uninterrupted run drew from epoch ``e + 1`` on, so both end with the same results.

    Args:
        seed: the run seed.
    """

    def __init__(self, seed: int) -> None:
        self.seed = int(seed)

    def epoch_seed(self, epoch: int) -> int:
        """The seed used for ``epoch``."""
        return (self.seed * 1_000_003 + epoch * 7919) % (2**31 - 1)

    def on_train_epoch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        s = self.epoch_seed(trainer.current_epoch)
        random.seed(s)
        np.random.seed(s)
        torch.manual_seed(s)


class NaNGuard(pl.Callback):
    """Stop the run with a clear message when a training loss is not finite.

    Args:
        describe: returns where the run is (for example ``"bucket 3 (task push-wall), step 1234"``); defaults to
            the epoch and global step.
    """

    def __init__(self, describe: Callable[[pl.Trainer], str] | None = None) -> None:
        self.describe = describe

    def on_train_batch_end(
        self, trainer: pl.Trainer, pl_module: pl.LightningModule, outputs: Any, batch: Any, batch_idx: int
    ) -> None:
        loss = outputs.get("loss") if isinstance(outputs, dict) else outputs
        if loss is None:
            return
        if not torch.isfinite(loss.detach()).all():
            where = (
                self.describe(trainer)
                if self.describe
                else f"epoch {trainer.current_epoch}, step {trainer.global_step}"
            )
            raise NonFiniteLossError(
                f"training loss became {loss.item()} at {where}; lower the learning rate or check the data"
            )
