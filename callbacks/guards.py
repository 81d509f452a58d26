"""Callbacks every run uses: a reproducible seed per epoch and a stop on a non-finite loss."""

from __future__ import annotations

import random
from collections.abc import Callable
from typing import Any

import lightning.pytorch as pl
import numpy as np
import torch

from configs.errors import NonFiniteLossError  # noqa: F401 - raised here, and imported from here by callers
from configs.kernel import epoch_seed


class ReleaseFreedMemory(pl.Callback):
    """At every epoch's start, give the kept heap's free pages back (:func:`configs.kernel.release_freed_memory`).

    Only where memory comes from changes, never what is computed; it holds no state, so resume is unaffected.
    """

    def on_train_epoch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        from configs.kernel import release_freed_memory

        release_freed_memory()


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
        return epoch_seed(self.seed, epoch)

    def on_train_epoch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        s = self.epoch_seed(trainer.current_epoch)
        random.seed(s)
        np.random.seed(s)
        torch.manual_seed(s)


class NaNGuard(pl.Callback):
    """Stop the run with a clear message when a training loss is not finite, before any checkpoint holds it.

    Reading a loss on the host waits for the device (a GPU's whole queue of work) and costs about as much as a
    small model's step on a CPU, so the guard only ORs every loss's non-finiteness into a flag on the device and
    reads the flag every ``every_n_steps`` steps, at every epoch end and before every checkpoint is written. A
    non-finite loss leaves non-finite weights behind it, so what is lost is at most those steps, never a
    checkpoint. A batch of several steps (``accepts_step_chunks``: a module that takes them in one Lightning batch
    returns a loss that is non-finite if any of theirs was) counts as its steps.

    Args:
        describe: returns where the run is (for example ``"bucket 3 (task push-wall), step 1234"``); defaults to
            the epoch and global step.
        every_n_steps: steps between reads of the flag (default: the trainer's ``log_every_n_steps``).
    """

    accepts_step_chunks = True

    def __init__(self, describe: Callable[[pl.Trainer], str] | None = None, *,
                 every_n_steps: int | None = None) -> None:
        self.describe = describe
        self.every_n_steps = every_n_steps
        self._bad: torch.Tensor | None = None
        self._since = 0  # the first step the flag covers
        self._checked = 0  # global step at the last read

    def on_train_batch_end(
        self, trainer: pl.Trainer, pl_module: pl.LightningModule, outputs: Any, batch: Any, batch_idx: int
    ) -> None:
        loss = outputs.get("loss") if isinstance(outputs, dict) else outputs
        if loss is None:
            return
        bad = torch.isfinite(loss.detach()).logical_not().any()
        self._bad = bad if self._bad is None else self._bad.logical_or_(bad)
        n = max(1, self.every_n_steps or trainer.log_every_n_steps or 1)
        if trainer.global_step // n != self._checked // n:
            self.check(trainer)

    def on_train_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self.check(trainer)

    def on_validation_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self.check(trainer)

    def on_save_checkpoint(self, trainer: pl.Trainer, pl_module: pl.LightningModule,
                           checkpoint: dict[str, Any]) -> None:
        self.check(trainer)

    def check(self, trainer: pl.Trainer) -> None:
        """Read the flag (one host sync) and raise :class:`NonFiniteLossError` if a loss since the last read was
        not finite."""
        bad, self._bad = self._bad, None
        since, self._since, self._checked = self._since, trainer.global_step, trainer.global_step
        if bad is None or not bool(bad):
            return
        where = (self.describe(trainer) if self.describe
                 else f"epoch {trainer.current_epoch}, step {trainer.global_step}")
        steps = (f"step {since + 1}" if trainer.global_step <= since + 1
                 else f"steps {since + 1} to {trainer.global_step}")
        raise NonFiniteLossError(
            f"training loss became NaN or infinite in {steps} (at {where}); lower the learning rate or check the data"
        )
