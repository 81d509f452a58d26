"""What the generative-replay strategies ask of the run's Trainer: rank, barrier, loggers, progress, a quiet nested
Trainer.

Bucket-event work (generation, side-model training) runs on rank 0 only, and the other ranks wait at a barrier; the
side models' losses go to the run's own loggers.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import lightning.pytorch as pl

if TYPE_CHECKING:
    from lifelong.learner import Learner


def rank_zero_work(trainer: pl.Trainer) -> bool:
    return trainer.is_global_zero


class RunLoggers:
    """The run's Lightning loggers as the one logger ``train_generator`` takes: generator and critic losses go to
    ``metrics.csv`` and TensorBoard as ``<strategy>/<model>/<loss>``, at the generator's own step count."""

    def __init__(self, loggers: Sequence[Any]) -> None:
        self.loggers = list(loggers)

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        for logger in self.loggers:
            logger.log_metrics(dict(metrics), step=step)

    def save(self) -> None:
        """Write what the loggers hold in memory (before a side model's checkpoint)."""
        for logger in self.loggers:
            logger.save()

    @classmethod
    def of(cls, trainer: pl.Trainer) -> RunLoggers | None:
        """The trainer's loggers, or None when it has none (the training loops then log nothing)."""
        return cls(trainer.loggers) if trainer.loggers else None


def barrier(trainer: pl.Trainer) -> None:
    if trainer.world_size > 1:
        trainer.strategy.barrier()


def accelerator(learner: Learner) -> str:
    return "gpu" if learner.device.type == "cuda" else "cpu"


def run_precision(trainer: pl.Trainer) -> str:
    """The run's Lightning precision (``trainer.precision``), for the side models' own training loops."""
    return str(trainer.precision)


def precision_context(trainer: pl.Trainer):
    """The run's autocast (``bf16-mixed``: bfloat16; ``32-true``: none) for the strategy's forward passes outside
    Lightning's steps: sampling the replay, labelling it and the probes, as the learner's own steps run."""
    return trainer.precision_plugin.forward_context()


def show_progress(trainer: pl.Trainer) -> bool:
    """Show progress bars for the strategy's own long work (generator training) when the run shows its own."""
    return trainer.is_global_zero and trainer.progress_bar_callback is not None
