"""Checkpoints that survive a kill at any moment.

Lightning writes a checkpoint straight to its final path, so a run killed mid-write leaves a truncated ``last.ckpt``.
:class:`AtomicCheckpointIO` writes to a temporary file in the same folder and renames it into place, so the file
on disk is always either the previous complete checkpoint or the new complete one.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.plugins.io import TorchCheckpointIO


class AtomicCheckpointIO(TorchCheckpointIO):
    """Save with write-to-temporary-then-rename; load and remove as :class:`TorchCheckpointIO` does."""

    def save_checkpoint(self, checkpoint: dict[str, Any], path: str | Path, storage_options: Any = None) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        with open(tmp, "wb") as f:
            torch.save(checkpoint, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)


def last_checkpoint_callback(dirpath: str | Path) -> ModelCheckpoint:
    """A :class:`ModelCheckpoint` that keeps ``last.ckpt`` current after every training epoch (the resume point)."""
    return ModelCheckpoint(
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
    return ModelCheckpoint(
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
