"""Multitask: all tasks' demonstrations at once (thesis section 2.5.3, the upper baseline).

The stream becomes a single bucket holding every task of the benchmark (each task's whole demonstration set once,
also on CW20 where tasks repeat); its epochs are the preset's ``train.epochs_per_bucket`` (the presets'
``strategy_overrides.multitask`` section sets 500 for ``paper``). With one bucket there are no task boundaries,
so the success matrix has two rows and only average success is reported.
"""

from __future__ import annotations

from envs.metaworld import BucketPart
from lifelong.strategy import Strategy
from lifelong.stream import Stream, StreamBucket


class MultitaskStrategy(Strategy):
    """Train on every task's data at once."""

    name = "multitask"
    # Every task at once in one bucket: the strategies made for a sequential stream
    # mean nothing beside it, and finetune is its opposite.
    conflicts_with = frozenset({"finetune", "packnet", "ewc", "l2", "tdgr", "dgr", "cril"})

    def adapt_stream(self, stream: Stream) -> Stream:
        parts = tuple(BucketPart(task=k, start=0.0, stop=1.0) for k in range(stream.num_tasks))
        merged = StreamBucket(index=0, parts=parts, epochs=stream.buckets[0].epochs)
        return stream.replace(buckets=(merged,), hard_boundaries=False)
