"""A quick success-rate estimate during memory training: greedy rollouts with the KV cache, logged as ``eval/success``;
and a line per epoch for a run without a progress bar (a background log).

The estimate runs in the training process (``workers=0``) on a fixed list of evaluation seeds, so it draws no random
numbers and a resumed run logs the same values; the final 1,000-trial evaluation of ``memory.fit`` uses every core
instead.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from typing import Any, TextIO

import lightning.pytorch as pl

from memory.rollout import close_envs, evaluate


class RolloutSuccess(pl.Callback):
    """Every ``every_n_epochs`` training epochs, roll the policy out on ``seeds`` and log ``eval/success``.

    Args:
        task: a task registered in :data:`memory.data.tasks.TASKS`.
        env_kwargs: its environment settings.
        seeds: evaluation seeds (:func:`memory.rollout.eval_seeds`).
        every_n_epochs: how often.
        wave: episodes stepped together.
    """

    def __init__(
        self, *, task: str, env_kwargs: Mapping[str, Any], seeds: Sequence[int], every_n_epochs: int, wave: int = 64
    ) -> None:
        self.task, self.env_kwargs, self.seeds = task, dict(env_kwargs), list(seeds)
        self.every_n_epochs, self.wave = int(every_n_epochs), int(wave)
        self._envs: list[Any] = []  # kept from one estimate to the next: a Memory Gym env is a process to start

    def on_train_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if self.every_n_epochs <= 0 or (trainer.current_epoch + 1) % self.every_n_epochs:
            return
        model = pl_module.model
        result = evaluate(pl_module.model_spec, model.state_dict(), task=self.task, env_kwargs=self.env_kwargs,
                          seeds=self.seeds, workers=0, wave=self.wave, model=model, envs=self._envs)
        pl_module.log("eval/success", result["success_rate"], on_epoch=True, on_step=False)

    def on_fit_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        close_envs(self._envs)

    def on_exception(self, trainer: pl.Trainer, pl_module: pl.LightningModule, exception: BaseException) -> None:
        close_envs(self._envs)


class EpochLine(pl.Callback):
    """One line an epoch: epoch, training and held-out losses and accuracies, the last success estimate, the run's
    wall time. It is written once the epoch's metrics are all in (at the next epoch's start, or the end of training),
    as the module and :class:`RolloutSuccess` log theirs at the epoch's end.

    Args:
        epochs: the run's epochs, for ``epoch k/N``.
        clock: returns the run's seconds so far (:meth:`callbacks.checkpoint.RunClock.elapsed`).
        stream: where the lines go (default stderr).
    """

    NAMES = (("loss/total_epoch", "loss"), ("loss/memory_epoch", "memory loss"), ("train/acc_epoch", "train acc"),
             ("val/loss_il", "val loss"), ("val/acc", "val acc"), ("val/acc_memory", "val acc at memory steps"),
             ("eval/success", "success"))

    def __init__(self, *, epochs: int, clock: Any = None, stream: TextIO | None = None) -> None:
        self.epochs, self.clock, self.stream = int(epochs), clock, stream
        self._ended: int | None = None  # the epoch whose line is due

    def on_train_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._ended = trainer.current_epoch

    def on_train_epoch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._write(trainer)

    def on_train_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._write(trainer)

    def _write(self, trainer: pl.Trainer) -> None:
        if self._ended is None or not trainer.is_global_zero:
            return
        metrics = trainer.callback_metrics
        parts = [f"{label} {float(metrics[key]):.4f}" for key, label in self.NAMES if key in metrics]
        took = f" ({self.clock() / 60:.1f} min in all)" if self.clock is not None else ""
        print(f"[memory] epoch {self._ended + 1}/{self.epochs}: {', '.join(parts)}{took}",
              file=self.stream or sys.stderr, flush=True)
        self._ended = None
