"""Checkpoints that survive a kill at any moment.

Lightning writes a checkpoint straight to its final path, so a run killed mid-write leaves a truncated ``last.ckpt``.
:class:`AtomicCheckpointIO` writes to a temporary file in the same folder and renames it into place, so the file
on disk is always either the previous complete checkpoint or the new complete one. It also keeps the ``last.ckpt``
it replaces as ``last.prev.ckpt``: a resume point to fall back on when something outside the run (a full disk, a
copy that stopped) damages the current one.
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import torch
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.plugins.io import TorchCheckpointIO

from configs.resume import CONFIG_KEY
from configs.run import LAST, PREVIOUS, atomic_file, link_atomic


class AtomicCheckpointIO(TorchCheckpointIO):
    """Save with write-to-temporary-then-rename, keeping the replaced ``last.ckpt`` as ``last.prev.ckpt``; load and
    remove as :class:`TorchCheckpointIO` does.

    The previous file gets its second name before the new one is renamed over it, so a kill at any moment leaves a
    complete ``last.ckpt`` in place.

    Args:
        keep_previous: keep the replaced ``last.ckpt`` as ``last.prev.ckpt`` (off for side models' checkpoints,
            whose steps are cheap to redo).
    """

    def __init__(self, keep_previous: bool = True) -> None:
        super().__init__()
        self.keep_previous = keep_previous

    def save_checkpoint(self, checkpoint: dict[str, Any], path: str | Path, storage_options: Any = None) -> None:
        path = Path(path)

        def keep_previous() -> None:
            if self.keep_previous and path.name == LAST and path.is_file():
                link_atomic(path, path.with_name(PREVIOUS))

        with atomic_file(path, before_replace=keep_previous) as f:
            torch.save(checkpoint, f)


class RunClock(pl.Callback):
    """A run's wall seconds across the processes that ran it, carried in every checkpoint.

    A resumed process goes on from the seconds its checkpoint saved, so the time between a process's last checkpoint
    and its kill (work that is redone) is not counted, and the time the resumed process spends is.

    Args:
        started: when this process's part began (``time.time()``; default now).
    """

    def __init__(self, started: float | None = None) -> None:
        self.started = time.time() if started is None else float(started)  # this process
        self.before = 0.0  # seconds of the run's earlier processes, up to their last checkpoint
        self.processes = 1

    def elapsed(self) -> float:
        """Wall seconds of the run so far, over all its processes."""
        return self.before + (time.time() - self.started)

    def state_dict(self) -> dict[str, Any]:
        return {"seconds": self.elapsed(), "processes": self.processes}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.before = float(state_dict["seconds"])
        self.processes = int(state_dict["processes"]) + 1


class FlushLogs(pl.Callback):
    """Writes the loggers' buffered rows before every checkpoint: a run resumed from it then has every row logged up
    to its resume point (the CSV logger keeps up to ``flush_logs_every_n_steps`` rows in memory)."""

    def on_save_checkpoint(self, trainer: pl.Trainer, pl_module: pl.LightningModule,
                           checkpoint: dict[str, Any]) -> None:
        for logger in trainer.loggers:
            logger.save()


class SavedConfig(pl.Callback):
    """Carries the run's saved config in every checkpoint (``checkpoint["run_config"]``), so that a damaged
    ``config.yaml`` can be restored from the checkpoint a run resumes from.

    Args:
        config: the config as saved in the run folder's ``config.yaml``.
    """

    def __init__(self, config: Mapping[str, Any]) -> None:
        self.config = dict(config)

    def on_save_checkpoint(self, trainer: pl.Trainer, pl_module: pl.LightningModule,
                           checkpoint: dict[str, Any]) -> None:
        checkpoint[CONFIG_KEY] = self.config


class RunCheckpoint(ModelCheckpoint):
    """A :class:`ModelCheckpoint` whose state survives a moved run folder.

    Lightning drops the best score and the best-k table when the folder in a checkpoint differs from this one, so a
    resumed copy of a run would compare its next validation against no best at all (and overwrite ``best.ckpt`` with
    worse weights). Paths of the old folder are mapped onto this one instead.
    """

    @property
    def state_key(self) -> str:
        # ModelCheckpoint's own key, so that checkpoints written before this class existed restore into it
        return super().state_key.replace(type(self).__qualname__, ModelCheckpoint.__qualname__, 1)

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        old = state_dict.get("dirpath")
        if old and self.dirpath and old != self.dirpath:
            def moved(p: Any) -> Any:
                return os.path.join(self.dirpath, os.path.relpath(p, old)) if isinstance(p, str) and p else p

            state_dict = {**state_dict, "dirpath": self.dirpath,
                          **{k: moved(state_dict.get(k)) for k in ("best_model_path", "kth_best_model_path",
                                                                   "last_model_path") if k in state_dict},
                          "best_k_models": {moved(k): v for k, v in (state_dict.get("best_k_models") or {}).items()}}
        super().load_state_dict(state_dict)


def last_checkpoint_callback(dirpath: str | Path) -> ModelCheckpoint:
    """A :class:`ModelCheckpoint` that keeps ``last.ckpt`` current after every training epoch (the resume point)."""
    return RunCheckpoint(
        dirpath=str(dirpath),
        filename="last",
        save_last=False,
        save_top_k=1,
        every_n_epochs=1,
        save_on_train_epoch_end=True,
        enable_version_counter=False,
    )


def best_checkpoint_callback(dirpath: str | Path, monitor: str, *, mode: str = "min") -> ModelCheckpoint:
    """A :class:`ModelCheckpoint` that keeps ``best.ckpt``: the weights with the best ``monitor`` value so far.

    It saves after validation, so ``monitor`` must be a metric logged in ``validation_step``. Its best score travels
    in ``last.ckpt`` (the callback's state), so a resumed run goes on comparing against the same best.
    """
    return RunCheckpoint(
        dirpath=str(dirpath),
        filename="best",
        monitor=monitor,
        mode=mode,
        save_last=False,
        save_top_k=1,
        save_on_train_epoch_end=False,
        auto_insert_metric_name=False,
        enable_version_counter=False,
    )
