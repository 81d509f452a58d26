"""Meta-World continual-learning benchmarks: a stream is a list of buckets, each a mixture of task parts.

The benchmarks themselves are data (``envs/benchmarks/metaworld.yaml``); this file only turns that data into
frozen dataclasses. Hard task boundaries (CW10, CW20) are the one-task-per-bucket special case, so blurry
boundaries (BB10) need no special code downstream.

Examples:
    >>> bench = get_benchmark("bb10")
    >>> bench.tasks[0], len(bench.buckets), bench.hard_boundaries
    ('hammer-v3', 10, False)
    >>> [len(bucket_indices(p, 100)) for b in bench.buckets[:2] for p in b.parts if p.task == 0]
    [50, 50]
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import yaml
from metaworld.env_dict import ALL_V3_ENVIRONMENTS

BENCHMARK_FILE = Path(__file__).resolve().parent.parent / "benchmarks" / "metaworld.yaml"
MAX_LENGTHS_FILE = BENCHMARK_FILE.with_name("max_lengths.yaml")

TASK_NAMES: tuple[str, ...] = tuple(sorted(ALL_V3_ENVIRONMENTS))
"""Every Meta-World v3 environment name accepted as a task (e.g. ``"hammer-v3"``)."""


class UnknownNameError(ValueError):
    """A benchmark or task name that is not known; the message lists the accepted names."""

    def __init__(self, kind: str, value: object, accepted: Sequence[str], note: str = "") -> None:
        super().__init__(f"unknown {kind} {value!r}; accepted: {', '.join(accepted)}{note}")
        self.value = value
        self.accepted = tuple(accepted)


def canonical_task(name: str) -> str:
    """Return the Meta-World v3 id for ``name``, accepting the bare form (``"hammer"`` -> ``"hammer-v3"``).

    Args:
        name: a task name, with or without the ``-v3`` suffix.

    Returns:
        The entry of :data:`TASK_NAMES`.

    Raises:
        UnknownNameError: if no v3 task has this name.
    """
    name = name.strip()
    for candidate in (name, f"{name}-v3"):
        if candidate in ALL_V3_ENVIRONMENTS:
            return candidate
    raise UnknownNameError("Meta-World task", name, TASK_NAMES, note=" (the -v3 may be left off: hammer, push-wall)")


@dataclass(frozen=True)
class BucketPart:
    """A fraction ``[start, stop)`` of the demonstration indices of one task.

    Args:
        task: index into :attr:`Benchmark.tasks` (also the one-hot task id).
        start: first fraction of the task's demonstrations, in [0, 1).
        stop: end fraction (exclusive), in (0, 1].
    """

    task: int
    start: float
    stop: float

    def __post_init__(self) -> None:
        if not 0.0 <= self.start < self.stop <= 1.0:
            raise ValueError(f"need 0 <= start < stop <= 1, got [{self.start}, {self.stop})")


@dataclass(frozen=True)
class Bucket:
    """One contiguous piece of the stream: the data the learner may see at once.

    Args:
        parts: the task parts mixed in this bucket.
    """

    parts: tuple[BucketPart, ...]

    @property
    def tasks(self) -> tuple[int, ...]:
        """Distinct task indices in this bucket, in order of first appearance."""
        return tuple(dict.fromkeys(p.task for p in self.parts))


@dataclass(frozen=True)
class Benchmark:
    """A named stream of buckets over a fixed list of unique Meta-World tasks.

    Args:
        name: benchmark name (``"cw10"``, ``"cw20"``, ``"bb10"``, ``"custom"``).
        tasks: unique Meta-World v3 env names; the one-hot dimension is ``len(tasks)``.
        buckets: the stream, in training order.
    """

    name: str
    tasks: tuple[str, ...]
    buckets: tuple[Bucket, ...]

    @property
    def hard_boundaries(self) -> bool:
        """True iff every bucket holds exactly one task with its full ``[0, 1)`` range."""
        return all(
            len(b.parts) == 1 and b.parts[0].start == 0.0 and b.parts[0].stop == 1.0 for b in self.buckets
        )


def _fraction(x: float) -> Fraction:
    # Fractions like 1/3 arrive as floats; snap them back so 100 demos split 34/33/33 exactly.
    return Fraction(x).limit_denominator(1_000_000)


def bucket_indices(part: BucketPart, n: int) -> range:
    """Which of the ``n`` demonstrations of ``part.task`` belong to ``part``.

    Boundaries are ``ceil(fraction * n)``, so contiguous parts of a task partition ``range(n)`` exactly and
    their sizes differ by at most one (100 over 2 parts: 50/50; over 3: 34/33/33).

    Args:
        part: the bucket part.
        n: number of demonstrations of that task.

    Returns:
        The demonstration indices (a ``range``).
    """
    return range(math.ceil(_fraction(part.start) * n), math.ceil(_fraction(part.stop) * n))


def _sequential(n_tasks: int, order: Sequence[int]) -> tuple[Bucket, ...]:
    return tuple(Bucket(parts=(BucketPart(task=t, start=0.0, stop=1.0),)) for t in order)


def _blurry(n_tasks: int) -> tuple[Bucket, ...]:
    parts: list[list[BucketPart]] = [[] for _ in range(n_tasks)]
    for t in range(n_tasks):
        spread = range(max(0, t - 1), min(n_tasks, t + 2))
        for m, b in enumerate(spread):
            parts[b].append(BucketPart(task=t, start=m / len(spread), stop=(m + 1) / len(spread)))
    return tuple(Bucket(parts=tuple(p)) for p in parts)


def _build(name: str, names: Sequence[str], stream: str, repeat: int = 1) -> Benchmark:
    canonical = [canonical_task(t) for t in names]
    unique = tuple(dict.fromkeys(canonical))
    order = [unique.index(t) for t in canonical] * repeat
    if stream == "sequential":
        buckets = _sequential(len(unique), order)
    elif stream == "blurry":
        if len(unique) != len(canonical) or repeat != 1:
            raise ValueError("a blurry stream needs unique tasks and repeat: 1")
        buckets = _blurry(len(unique))
    else:
        raise UnknownNameError("stream kind", stream, ("sequential", "blurry"))
    return Benchmark(name=name, tasks=unique, buckets=buckets)


@functools.cache
def _specs() -> dict[str, dict[str, Any]]:
    with open(BENCHMARK_FILE) as f:
        return yaml.safe_load(f)


@functools.cache
def max_lengths() -> dict[str, int]:
    """Measured maximum scripted-demonstration length per task (``envs/benchmarks/max_lengths.yaml``).

    The table was measured for n=100, seed 0; the true maximum of a given data set is
    ``demo_stats(td)["max_length"]``.

    Returns:
        ``{task: max_length}`` for the tasks in the table.
    """
    with open(MAX_LENGTHS_FILE) as f:
        return {task: int(row["max_length"]) for task, row in yaml.safe_load(f).items()}


BENCHMARK_NAMES: tuple[str, ...] = (*_specs(), "custom")
"""Accepted benchmark names; ``"custom"`` needs ``tasks``."""


def get_benchmark(name: str, tasks: Sequence[str] | str | None = None) -> Benchmark:
    """Build a benchmark by name.

    Args:
        name: one of :data:`BENCHMARK_NAMES` (case-insensitive).
        tasks: for ``"custom"`` only: task names in stream order (a sequence or a comma-separated string such
            as ``"hammer,push-v3"``); ``-v3`` may be left off. A repeated task reuses its one-hot id.

    Returns:
        The :class:`Benchmark`; ``custom`` has one bucket per listed task (hard boundaries).

    Raises:
        UnknownNameError: for an unknown benchmark or task name.
        ValueError: if ``tasks`` is missing for ``custom`` or given for a named benchmark.
    """
    key = name.strip().lower()
    if key not in BENCHMARK_NAMES:
        raise UnknownNameError("benchmark", name, BENCHMARK_NAMES)
    if key == "custom":
        if isinstance(tasks, str):
            tasks = [t for t in tasks.split(",") if t.strip()]
        if not tasks:
            raise ValueError("benchmark 'custom' needs a non-empty list of tasks")
        return _build("custom", tasks, "sequential")
    if tasks is not None:
        raise ValueError(f"tasks are only accepted for 'custom', not for {name!r}")
    spec = _specs()[key]
    return _build(key, spec["tasks"], spec["stream"], spec.get("repeat", 1))
