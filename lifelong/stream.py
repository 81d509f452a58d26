"""A stream is a list of buckets, each a mixture of task parts, trained for a fixed number of epochs.

The bucket is a pure function of training progress: epoch ``e`` belongs to the bucket whose epoch range holds it
(:meth:`Stream.position`), so one ``Trainer.fit`` covers the whole stream and checkpoints, loggers and resume stay
continuous. Hard task boundaries (CW10, CW20) are the one-task-per-bucket special case; blurry streams (BB10) need
no special code. Strategies may reshape a stream before training (:meth:`Strategy.adapt_stream`): Multitask merges
it into one bucket; PackNet can lengthen each bucket by its retraining epochs.

Examples:
    >>> from envs.metaworld import get_benchmark
    >>> s = Stream.from_benchmark(get_benchmark("cw10"), epochs_per_bucket=3)
    >>> s.total_epochs, s.position(7), s.bucket_tasks
    (30, (2, 1), [0, 1, 2, 3, 4, 5, 6, 7, 8, 9])
"""

from __future__ import annotations

import bisect
import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the envs package is data in, never imported at module load for type names only
    from envs.metaworld import Benchmark, BucketPart


@dataclass(frozen=True)
class StreamBucket:
    """One bucket of the stream.

    Args:
        index: 0-based position in the stream.
        parts: task parts (``envs.metaworld.BucketPart``: task id and a fraction of its demonstrations).
        epochs: training epochs spent on this bucket.
    """

    index: int
    parts: tuple[BucketPart, ...]
    epochs: int

    @property
    def tasks(self) -> tuple[int, ...]:
        """Distinct task ids of the bucket, in order of first appearance."""
        return tuple(dict.fromkeys(p.task for p in self.parts))


@dataclass(frozen=True)
class Stream:
    """The buckets of a run, their epoch ranges, and whether task boundaries are exposed.

    Args:
        task_names: the benchmark's unique tasks; the one-hot dimension is ``len(task_names)``.
        buckets: the stream in training order.
        hard_boundaries: True when each bucket is exactly one whole task (task events fire only then).
        name: the benchmark name.
    """

    task_names: tuple[str, ...]
    buckets: tuple[StreamBucket, ...]
    hard_boundaries: bool
    name: str = "custom"

    def __post_init__(self) -> None:
        if not self.buckets:
            raise ValueError("a stream needs at least one bucket")
        for i, b in enumerate(self.buckets):
            if b.index != i:
                raise ValueError(f"bucket {i} has index {b.index}")
            if b.epochs < 1:
                raise ValueError(f"bucket {i} has {b.epochs} epochs; need at least 1")

    @classmethod
    def from_benchmark(cls, benchmark: Benchmark, *, epochs_per_bucket: int) -> Stream:
        """One stream bucket per benchmark bucket, each trained ``epochs_per_bucket`` epochs."""
        buckets = tuple(
            StreamBucket(index=i, parts=tuple(b.parts), epochs=int(epochs_per_bucket))
            for i, b in enumerate(benchmark.buckets)
        )
        return cls(
            task_names=tuple(benchmark.tasks),
            buckets=buckets,
            hard_boundaries=bool(benchmark.hard_boundaries),
            name=benchmark.name,
        )

    def replace(self, **changes) -> Stream:
        """A copy with some fields changed; new buckets are re-indexed 0..n-1."""
        if "buckets" in changes:
            changes["buckets"] = tuple(dataclasses.replace(b, index=i) for i, b in enumerate(changes["buckets"]))
        return dataclasses.replace(self, **changes)

    @property
    def num_tasks(self) -> int:
        return len(self.task_names)

    @property
    def num_buckets(self) -> int:
        return len(self.buckets)

    @property
    def starts(self) -> list[int]:
        """First epoch of every bucket."""
        out, e = [], 0
        for b in self.buckets:
            out.append(e)
            e += b.epochs
        return out

    @property
    def total_epochs(self) -> int:
        return sum(b.epochs for b in self.buckets)

    def position(self, epoch: int) -> tuple[int, int]:
        """``(bucket_index, epoch_in_bucket)`` of a global epoch.

        Raises:
            ValueError: past the end of the stream.
        """
        if not 0 <= epoch < self.total_epochs:
            raise ValueError(f"epoch {epoch} is outside the stream's {self.total_epochs} epochs")
        b = bisect.bisect_right(self.starts, epoch) - 1
        return b, epoch - self.starts[b]

    def is_last_epoch_of_bucket(self, epoch: int) -> bool:
        b, e = self.position(epoch)
        return e == self.buckets[b].epochs - 1

    @property
    def bucket_tasks(self) -> list[int] | None:
        """The task trained in each bucket for hard-boundary streams (``lifelong.metrics`` input), else None."""
        if not self.hard_boundaries:
            return None
        return [b.parts[0].task for b in self.buckets]

    def describe_bucket(self, index: int) -> str:
        """Human-readable bucket label, e.g. ``"bucket 3/10 (push-wall-v3)"``."""
        names = ", ".join(self.task_names[t] for t in self.buckets[index].tasks)
        return f"bucket {index + 1}/{self.num_buckets} ({names})"
