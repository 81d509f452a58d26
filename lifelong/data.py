"""Demonstrations -> per-bucket TensorDicts and replay buffers -> the batches of each epoch.

Every batch is a TensorDict with the keys in :data:`BATCH_KEYS`. The current bucket's data is mixed with the
strategies' named :class:`BatchSource` s in fixed proportions (TorchRL's ``ReplayBufferEnsemble`` idea): a source
of weight ``w`` fills a fraction ``w`` of every batch, the current bucket the rest, and an epoch is one pass over the
current bucket's data. So t-DGR's replay ratio ``r`` is simply a source of weight ``r``.

Batches are drawn from a generator seeded by ``(seed, epoch)``, never from global state, so a resumed run draws
exactly the batches of the uninterrupted one; under DDP every rank draws the same plan and takes every
``world_size``-th batch (data are sharded, ranks get equal batch counts).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import lightning.pytorch as pl
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer, TensorDictReplayBuffer

from configs.kernel import derive_seed
from configs.keys import ACTION, OBS, TASK, TRAJECTORY
from configs.run import atomic_folder
from lifelong.stream import Stream, StreamBucket

BATCH_KEYS: tuple[str, ...] = (OBS, ACTION, TASK)


def make_buffer(td: TensorDict) -> TensorDictReplayBuffer:
    """A TensorDict replay buffer holding exactly ``td`` (plain storage and sampler: no compiled extension)."""
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(max(1, td.shape[0])), batch_size=None)
    if td.shape[0]:
        rb.extend(td)
    return rb


def _buffer_tensordict(buffer: ReplayBuffer) -> TensorDict | None:
    # Fast path: index the storage's TensorDict directly (4x cheaper per batch than storage.__getitem__).
    storage = buffer.storage
    inner = getattr(storage, "_storage", None)
    if isinstance(inner, TensorDict):
        return inner[: len(storage)]
    return None


def buffer_rows(buffer: ReplayBuffer, index: torch.Tensor) -> TensorDict:
    """The entries of ``buffer`` at ``index`` (all keys), for batches drawn with a caller-seeded index rather than
    the buffer's own sampler (which would draw from global RNG state)."""
    td = _buffer_tensordict(buffer)
    return td[index] if td is not None else buffer.storage[index]


@dataclass
class BatchSource:
    """An extra named data source mixed into every training batch.

    Args:
        buffer: a TensorDict replay buffer whose entries hold at least :data:`BATCH_KEYS`.
        weight: the fraction of every batch drawn from this source (all sources together must stay below 1).

    Examples:
        >>> td = TensorDict({OBS: torch.zeros(10, 39), ACTION: torch.zeros(10, 4),
        ...                  TASK: torch.zeros(10, dtype=torch.long)}, batch_size=[10])
        >>> src = BatchSource.from_tensordict(td, weight=0.9)
        >>> len(src), src.weight
        (10, 0.9)
    """

    buffer: ReplayBuffer
    weight: float

    def __post_init__(self) -> None:
        if not 0.0 < self.weight < 1.0:
            raise ValueError(f"a batch source's weight must be in (0, 1), got {self.weight}")

    @classmethod
    def from_tensordict(cls, td: TensorDict, *, weight: float) -> BatchSource:
        return cls(buffer=make_buffer(td), weight=weight)

    def __len__(self) -> int:
        return len(self.buffer)

    def take(self, index: torch.Tensor) -> TensorDict:
        """The entries at ``index``, restricted to :data:`BATCH_KEYS`."""
        return buffer_rows(self.buffer, index).select(*BATCH_KEYS)


def _split_counts(n_batches: int, per_batch: float, cap: int | None = None) -> list[int]:
    # Integer counts per batch whose running sum tracks k * per_batch exactly (largest-remainder carry).
    def cum(k: int) -> int:
        c = math.floor(k * per_batch + 1e-9)
        return min(c, cap) if cap is not None else c

    return [cum(k + 1) - cum(k) for k in range(n_batches)]


class EpochBatches:
    """The batches of one epoch: the current bucket in a seeded shuffle, mixed with the batch sources.

    Args:
        current: the current bucket's data (keys :data:`BATCH_KEYS`).
        sources: named extra sources.
        batch_size: samples per batch (per rank).
        seed: seeds this epoch's shuffle.
        rank: this process' rank.
        world_size: number of ranks.
        steps_per_batch: ``1`` yields one TensorDict per batch; ``k > 1`` yields lists of ``k`` batches (the last
            list may be shorter), for a module that takes ``k`` optimizer steps per Lightning batch (see
            ``lifelong.learner.Learner``). The batches are the same either way.
        device: where the epoch's rows are gathered (None: where the data are).
    """

    def __init__(
        self,
        current: TensorDict,
        sources: Mapping[str, BatchSource],
        *,
        batch_size: int,
        seed: int,
        rank: int = 0,
        world_size: int = 1,
        steps_per_batch: int = 1,
        device: torch.device | str | None = None,
    ) -> None:
        self.current = current.select(*BATCH_KEYS)
        self.sources = {k: v for k, v in sorted(sources.items())}
        self.batch_size = int(batch_size)
        self.seed = int(seed)
        self.rank, self.world_size = int(rank), int(world_size)
        if steps_per_batch < 1:
            raise ValueError(f"steps_per_batch must be >= 1, got {steps_per_batch}")
        self.steps_per_batch = int(steps_per_batch)
        self.device = device
        total = sum(s.weight for s in self.sources.values())
        if total >= 1.0:
            raise ValueError(f"batch source weights sum to {total:.3f}; they must leave room for the current bucket")
        empty = [k for k, s in self.sources.items() if len(s) == 0]
        if empty:
            raise ValueError(f"batch sources {empty} are empty")
        self.current_per_batch = self.batch_size * (1.0 - total)
        n = self.current.shape[0]
        self.num_batches = max(1, math.ceil(n / self.current_per_batch - 1e-9)) if n else 0

    def __len__(self) -> int:
        return math.ceil(math.ceil(self.num_batches / self.world_size) / self.steps_per_batch)

    def plan(self) -> list[dict[str, torch.Tensor]]:
        """Per batch, the indices taken from ``"current"`` and from every source (all ranks, before sharding)."""
        g = torch.Generator().manual_seed(self.seed)
        n = self.current.shape[0]
        perm = torch.randperm(n, generator=g)
        cur_counts = _split_counts(self.num_batches, self.current_per_batch, cap=n)
        plans: list[dict[str, torch.Tensor]] = [{} for _ in range(self.num_batches)]
        off = 0
        for k, c in enumerate(cur_counts):
            plans[k]["current"] = perm[off : off + c]
            off += c
        for name, src in self.sources.items():
            counts = _split_counts(self.num_batches, self.batch_size * src.weight)
            need, size = sum(counts), len(src)
            # Without replacement within each pass over the source, like an epoch over a replay dataset.
            passes = [torch.randperm(size, generator=g) for _ in range(math.ceil(need / size))] or [perm[:0]]
            idx = torch.cat(passes)[:need]
            off = 0
            for k, c in enumerate(counts):
                plans[k][name] = idx[off : off + c]
                off += c
        return plans

    def __iter__(self) -> Iterator[TensorDict | list[TensorDict]]:
        epoch, bounds = self.epoch_rows()
        step, n = self.steps_per_batch, len(bounds) - 1
        for c in range(0, n, step):
            views = [epoch[bounds[k] : bounds[k + 1]] for k in range(c, min(c + step, n))]
            yield views if step > 1 else views[0]

    def epoch_rows(self) -> tuple[TensorDict, list[int]]:
        """This rank's batches of the epoch in one TensorDict, and the row bounds: batch ``k`` is rows
        ``bounds[k]:bounds[k + 1]`` (its current rows, then each source's rows, sources sorted by name).

        Gathered once per epoch, on ``device``, so that every batch is a view: indexing and concatenating a
        TensorDict per batch cost about a tenth of the learner's optimizer step at batch 32 on a core.
        """
        plans = self.plan()
        mine = [plans[k % self.num_batches] for k in self._rank_batches()]
        names = ["current", *self.sources]
        index = {name: torch.cat([p[name] for p in mine]) for name in names} if mine else {}
        bounds = [0]
        for p in mine:
            bounds.append(bounds[-1] + sum(p[name].numel() for name in names))
        if not mine:
            epoch = self.current[:0]
        elif not self.sources:
            epoch = self.current[index["current"]]
        else:
            tables = [self.current[index["current"]], *(self.sources[k].take(index[k]) for k in names[1:])]
            offsets, start = [], 0
            for t in tables:
                offsets.append(start)
                start += t.shape[0]
            order = []
            for p in mine:
                for j, name in enumerate(names):
                    c = p[name].numel()
                    order.append(torch.arange(offsets[j], offsets[j] + c))
                    offsets[j] += c
            epoch = torch.cat([t for t in tables if t.shape[0]], 0)[torch.cat(order)]
        if self.device is not None and torch.device(self.device).type != "cpu":
            epoch = epoch.to(self.device)
        return epoch, bounds

    def _rank_batches(self) -> range:
        # Every rank draws the same plan and takes every world_size-th batch, padded to equal counts.
        return range(self.rank, math.ceil(self.num_batches / self.world_size) * self.world_size, self.world_size)


def save_tensordict(td: TensorDict, path: str | Path) -> Path:
    """Write ``td`` as a memory-mapped TensorDict folder, atomically (a temporary folder renamed into place).

    For strategies' large state (replay buffers, generated data): save it in ``Strategy.artifact_dir`` and keep
    only the path in ``state_dict``, so checkpoints stay small and a killed write never leaves a half folder.
    """
    path = Path(path)
    with atomic_folder(path) as tmp:
        td.memmap(str(tmp))
    return path


def load_tensordict(path: str | Path) -> TensorDict:
    """Read a folder written by :func:`save_tensordict` back into memory."""
    return TensorDict.load_memmap(str(path)).clone()


def select_part(demos: TensorDict, part: Any, demos_per_task: int) -> TensorDict:
    """The steps of the demonstrations of ``part.task`` whose trajectory index falls in ``part``'s range."""
    from envs.metaworld import bucket_indices

    idx = bucket_indices(part, demos_per_task)
    traj = demos[TRAJECTORY]
    sel = demos[(traj >= idx.start) & (traj < idx.stop)]
    sel = sel.clone()
    sel.set(TASK, torch.full(sel.shape, part.task, dtype=torch.long))
    return sel


class EpochEvents(Protocol):
    """What the data module asks before it builds an epoch's batches (implemented by the stream dispatcher)."""

    def enter_epoch(self, trainer: pl.Trainer, epoch: int) -> Mapping[str, BatchSource]: ...


class StreamDataModule(pl.LightningDataModule):
    """Serves the current bucket of the stream, rebuilt every epoch (``reload_dataloaders_every_n_epochs=1``).

    Before building an epoch's batches it asks ``events.enter_epoch`` (the dispatcher), which fires any pending
    bucket events first (so a strategy's bucket-start replay is in the very first batch of the bucket) and returns
    the strategies' batch sources.

    Args:
        stream: the stream.
        demos: demonstrations per task id (flat step TensorDicts from ``envs.metaworld.collect_demonstrations``),
            or a callable returning them (called lazily, once).
        demos_per_task: trajectories per task (for splitting tasks across buckets).
        batch_size: samples per batch and rank.
        seed: the run seed.
        events: the dispatcher.
    """

    def __init__(
        self,
        *,
        stream: Stream,
        demos: Mapping[int, TensorDict] | Callable[[], Mapping[int, TensorDict]],
        demos_per_task: int,
        batch_size: int,
        seed: int,
        events: EpochEvents,
    ) -> None:
        super().__init__()
        self.stream = stream
        self._demos = demos
        self.demos_per_task = int(demos_per_task)
        self.batch_size = int(batch_size)
        self.seed = int(seed)
        self.events = events
        self._cache: dict[int, TensorDict] = {}

    @property
    def demos(self) -> Mapping[int, TensorDict]:
        if callable(self._demos):
            self._demos = self._demos()
        return self._demos

    def bucket_data(self, index: int) -> TensorDict:
        """All steps of bucket ``index`` (keys of the demonstrations plus :data:`TASK`), built once and cached."""
        if index not in self._cache:
            bucket: StreamBucket = self.stream.buckets[index]
            parts = [select_part(self.demos[p.task], p, self.demos_per_task) for p in bucket.parts]
            if len(self._cache) >= 2:  # the current bucket and one other (a strategy's look back) in memory
                self._cache.pop(next(iter(self._cache)))
            self._cache[index] = torch.cat(parts, 0) if len(parts) > 1 else parts[0]
        return self._cache[index]

    def bucket_buffer(self, index: int) -> TensorDictReplayBuffer:
        """Bucket ``index``'s data as a TensorDict replay buffer (for strategies that train on it, e.g. generators)."""
        return make_buffer(self.bucket_data(index))

    def train_dataloader(self) -> EpochBatches:
        trainer = self.trainer
        epoch = trainer.current_epoch if trainer is not None else 0
        epoch = min(epoch, self.stream.total_epochs - 1)
        sources = self.events.enter_epoch(trainer, epoch) if trainer is not None else {}
        bucket, _ = self.stream.position(epoch)
        # The module says how many optimizer steps it takes per Lightning batch (one unless it can batch them).
        module = trainer.lightning_module if trainer is not None else None
        steps = module.steps_per_loader_batch(trainer) if hasattr(module, "steps_per_loader_batch") else 1
        return EpochBatches(
            self.bucket_data(bucket),
            sources,
            batch_size=self.batch_size,
            seed=derive_seed(self.seed, "epoch", epoch),
            rank=trainer.global_rank if trainer is not None else 0,
            world_size=trainer.world_size if trainer is not None else 1,
            steps_per_batch=steps,
            device=trainer.strategy.root_device if trainer is not None else None,
        )

    def state_dict(self) -> dict[str, Any]:
        return {}


def load_demonstrations(
    task_names: Sequence[str],
    *,
    demos_per_task: int,
    max_steps: int,
    seed: int,
    workers: int | None = None,
    cache_dir: str | None = None,
    progress: bool = True,
) -> dict[int, TensorDict]:
    """Scripted demonstrations of every task (cached on disk by ``envs.metaworld``), keyed by task id.

    Without progress bars (a background log), a task whose demonstrations took more than a second (collected, not
    read from the cache) gets a line.
    """
    import sys
    import time

    from envs.metaworld import collect_demonstrations

    out = {}
    for k, name in enumerate(task_names):
        started = time.time()
        out[k] = collect_demonstrations(name, n=demos_per_task, max_steps=max_steps, seed=seed, workers=workers,
                                        cache_dir=cache_dir, progress=progress)
        seconds = time.time() - started
        if not progress and seconds > 1.0:
            print(f"[lifelong] demonstrations of {name}: {demos_per_task} collected in {seconds:.0f} s "
                  f"(task {k + 1} of {len(task_names)})", file=sys.stderr, flush=True)
    return out
