"""A fresh optimiser state at every bucket start (``train.reset_optimizer``).

Adam's moments after a bucket describe that bucket's loss surface; carried into the next bucket they set the
direction and size of its first steps. The thesis' reference code keeps one optimiser for the whole stream (the
default here); Continual World resets it at every task change. Resetting at bucket events, not task boundaries,
keeps it meaningful on blurry streams (BB10).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

import lightning.pytorch as pl

from lifelong.strategy import StreamCallback
from lifelong.stream import StreamBucket

if TYPE_CHECKING:
    from lifelong.learner import Learner


class ResetOptimizer(StreamCallback):
    """Clear every optimiser's per-parameter state (Adam's moments and step counts) when a bucket starts.

    The learning rate and other hyperparameters (the param groups) are kept; the first bucket starts fresh anyway.
    It runs before the strategies (``order`` -10), so a strategy that edits the optimiser state later (PackNet zeroes
    the moments of frozen weights when a phase starts) edits the fresh state. A kill between the reset and the next
    checkpoint re-runs the bucket start on resume, which resets the restored state again: the same result.
    """

    order: ClassVar[int] = -10

    def on_bucket_start(self, trainer: pl.Trainer, learner: Learner, bucket_index: int, bucket: StreamBucket) -> None:
        if bucket_index == 0:
            return
        for optimizer in trainer.optimizers:
            optimizer.state.clear()
