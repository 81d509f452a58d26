"""A quick success-rate estimate during memory training: greedy rollouts with the KV cache, logged as ``eval/success``.

Runs in the training process (``workers=0``) on a fixed list of evaluation seeds, so it draws no random numbers and
a resumed run logs the same values; the final 1,000-trial evaluation of ``memory.fit`` uses every core instead.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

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
