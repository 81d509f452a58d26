"""The strategy contract: how a continual-learning method plugs into the stream.

A strategy is a Lightning callback (so it also gets every Lightning hook, e.g. ``on_after_backward`` to mask
gradients, and its ``state_dict`` goes into the checkpoint) with a small extra contract, after Continual World's hook
set (on_task_start, on_task_end, get_auxiliary_loss, adjust_gradients):

* bucket events, always: ``on_bucket_start(trainer, learner, bucket_index, bucket)`` and ``on_bucket_end(...)``;
* task events, only when the stream exposes hard boundaries: ``on_task_start(trainer, learner, task, bucket_index)``
  and ``on_task_end(...)`` (nested inside the bucket events of that bucket);
* ``loss_terms(learner, batch) -> {name: scalar}``: extra loss terms; the learner adds them to the BC loss and logs
  each as ``loss/<name>``;
* ``batch_sources(learner) -> {name: BatchSource}``: extra data (replayed or generated) mixed into every batch of
  the epoch in fixed proportions (asked once per epoch, after the bucket events);
* ``eval_context(learner, task)``: a context manager around the evaluation of one task (PackNet swaps in that
  task's mask); strategies that need it set ``task_specific_eval = True`` so tasks are then rolled out one by one;
* ``eval_columns(stream)``: by default the success matrix has one column per task; a strategy may instead make
  each stream position a column of its own (:class:`EvalColumn`; PackNet on CW20, whose second pass is ten new
  tasks: N = 20), each rolled out inside ``eval_position_context(learner, task, position)``;
* ``adapt_stream(stream) -> stream``: reshape the stream before training (Multitask merges it into one bucket);
* ``state_dict``/``load_state_dict`` and ``state_key`` (two instances can coexist); large state (buffers) goes into
  ``artifact_dir(trainer)`` beside the checkpoints (``lifelong.data.save_tensordict``), and only its path goes
  into the state dict; ``resume_files(state)`` names those files, so ``--resume`` checks them before it starts;
* data access: ``trainer.datamodule.bucket_data(i)`` / ``.bucket_buffer(i)`` give bucket ``i``'s real data
  (e.g. to train a generator); ``self.position(trainer)`` gives ``(bucket_index, epoch_in_bucket)`` for
  phase-based methods (PackNet's retraining epochs, added to each bucket by ``adapt_stream``);
* ``name`` and ``conflicts_with``: composing conflicting strategies is refused (:func:`check_composition`).

:class:`StreamDispatcher` turns Lightning's epochs into these events. The bucket is a pure function of the epoch;
which events have fired is dispatcher state saved in every checkpoint, so a run resumed at any epoch fires each
bucket event exactly once over its whole life (a kill between a bucket's start and the next checkpoint re-runs
that start after resume, from the same seeded RNG state: bucket-start work must therefore depend only on the
checkpointed state, which is what makes it safe to redo).
"""

from __future__ import annotations

import contextlib
import random
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import lightning.pytorch as pl
import numpy as np
import torch
from tensordict import TensorDict

from lifelong.data import BatchSource, derive_seed
from lifelong.stream import Stream, StreamBucket

if TYPE_CHECKING:
    from lifelong.learner import Learner


@dataclass(frozen=True)
class EvalColumn:
    """One column of the success matrix when a strategy evaluates stream positions (see ``Strategy.eval_columns``).

    Args:
        name: the column label (e.g. ``"hammer-v3#2"`` for a task's second stream position).
        task: the task rolled out (environment and one-hot).
        position: the stream position (0-based bucket) the column stands for.
    """

    name: str
    task: int
    position: int


class StreamCallback(pl.Callback):
    """A callback that receives the stream's bucket (and, where exposed, task) events.

    ``order`` sorts the receivers of an event: strategies (0) act before run-level callbacks such as evaluation
    (100), so evaluation at a bucket end sees the strategy's final state for that bucket.
    """

    order: ClassVar[int] = 50

    def on_bucket_start(self, trainer: pl.Trainer, learner: Learner, bucket_index: int, bucket: StreamBucket) -> None:
        """Before the first epoch of a bucket (and before its first batch is drawn)."""

    def on_bucket_end(self, trainer: pl.Trainer, learner: Learner, bucket_index: int, bucket: StreamBucket) -> None:
        """After the last epoch of a bucket, before that epoch's checkpoint is written."""

    def on_task_start(self, trainer: pl.Trainer, learner: Learner, task: int, bucket_index: int) -> None:
        """Hard-boundary streams only: task ``task`` (its one-hot id) starts at stream position ``bucket_index``."""

    def on_task_end(self, trainer: pl.Trainer, learner: Learner, task: int, bucket_index: int) -> None:
        """Hard-boundary streams only: task ``task`` ends at stream position ``bucket_index``."""


class Strategy(StreamCallback):
    """Base class of continual-learning strategies (see the module docstring for the contract).

    Subclasses set ``name`` (the registry name) and, if needed, ``conflicts_with``.

    Examples:
        >>> class L2(Strategy):
        ...     name = "l2"
        ...     def loss_terms(self, learner, batch):
        ...         return {"l2": sum((p ** 2).sum() for p in learner.parameters()) * 0.0}
    """

    name: ClassVar[str] = "strategy"
    conflicts_with: ClassVar[frozenset[str]] = frozenset()
    task_specific_eval: ClassVar[bool] = False
    order: ClassVar[int] = 0

    @property
    def state_key(self) -> str:
        return self._generate_state_key(name=self.name)

    def adapt_stream(self, stream: Stream) -> Stream:
        """Reshape the stream before training (pure: called again on resume). Default: unchanged."""
        return stream

    def check_run(self, stream: Stream, *, max_steps: int) -> None:
        """Refuse, before any run folder is made, a run this strategy cannot do: ``stream`` is the adapted stream,
        ``max_steps`` the demonstrations' step limit. Raise :class:`configs.errors.UsageError` (or its
        ``ConfigError``) naming the option and what is accepted. Default: every run is accepted."""

    def resolved_options(self, options: Mapping[str, Any]) -> dict[str, Any]:
        """``options`` (this strategy's ``strategy_options``) with what the class fills in written out, for the run's
        ``config.yaml``: a run folder then says every setting it ran with. Building the strategy again from the
        result gives the same strategy. Default: ``options`` unchanged."""
        return dict(options)

    def loss_terms(self, learner: Learner, batch: TensorDict) -> dict[str, torch.Tensor]:
        """Named scalar loss terms added to the behavioural-cloning loss. Default: none."""
        return {}

    def batch_sources(self, learner: Learner) -> dict[str, BatchSource]:
        """Named extra batch sources for the coming epoch. Default: none."""
        return {}

    @contextlib.contextmanager
    def eval_context(self, learner: Learner, task: int) -> Iterator[None]:
        """Wraps the rollouts of ``task``. Default: nothing changes."""
        yield

    def eval_columns(self, stream: Stream) -> Sequence[EvalColumn] | None:
        """Columns of the success matrix, one per stream position, or None (default: one column per task)."""
        return None

    @contextlib.contextmanager
    def eval_position_context(self, learner: Learner, task: int, position: int) -> Iterator[None]:
        """Wraps the rollouts of a position column (see :meth:`eval_columns`). Default: ``eval_context(task)``."""
        with self.eval_context(learner, task):
            yield

    def position(self, trainer: pl.Trainer) -> tuple[int, int]:
        """``(bucket_index, epoch_in_bucket)`` of the epoch being trained (e.g. PackNet's retraining phase)."""
        return StreamDispatcher.find(trainer).position()

    def artifact_dir(self, trainer: pl.Trainer) -> Path:
        """A folder in the run folder for this strategy's large state (buffers), kept beside the checkpoints."""
        root = StreamDispatcher.find(trainer).artifact_root
        if root is None:
            raise RuntimeError("this run has no run folder for strategy artifacts")
        path = self.artifact_folder(root)
        path.mkdir(parents=True, exist_ok=True)
        return path

    def artifact_folder(self, root: str | Path) -> Path:
        """:meth:`artifact_dir` under the artifact root ``root`` (``RUN_DIR/strategy_state``), without a trainer."""
        return Path(root) / "".join(c if c.isalnum() or c in "-_." else "_" for c in self.state_key)

    def resume_files(self, state: Mapping[str, Any]) -> list[str]:
        """The files (relative to :meth:`artifact_dir`) that resuming from a checkpoint holding ``state`` (this
        strategy's state dict) reads. Default: none."""
        return []


def check_composition(strategies: Sequence[Strategy]) -> None:
    """Refuse duplicate or conflicting strategies.

    Raises:
        ValueError: naming the pair.
    """
    names = [s.name for s in strategies]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise ValueError(f"strategy {dupes[0]!r} is named twice")
    for i, a in enumerate(strategies):
        for b in strategies[i + 1 :]:
            if b.name in a.conflicts_with or a.name in b.conflicts_with:
                raise ValueError(f"strategies {a.name!r} and {b.name!r} cannot be composed (they conflict)")


def _seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)


class StreamDispatcher(pl.Callback):
    """Turns Lightning epochs into bucket and task events for every :class:`StreamCallback` of the trainer.

    Bucket starts fire when the data module asks for an epoch's batches (:meth:`enter_epoch`, called from
    ``train_dataloader``, which Lightning calls before ``on_train_epoch_start``); bucket ends fire in
    ``on_train_epoch_end`` of a bucket's last epoch, before Lightning's checkpoint callbacks (which always run
    last), and are followed by the per-bucket checkpoint ``bucket-XX.ckpt``.

    Args:
        stream: the (adapted) stream.
        seed: the run seed; global RNGs are reseeded from ``(seed, bucket)`` before each bucket event.
        checkpoint_dir: where ``bucket-XX.ckpt`` go (None: not written).
        artifact_root: where strategies keep large state (None: no run folder).
    """

    def __init__(
        self,
        stream: Stream,
        *,
        seed: int,
        checkpoint_dir: str | Path | None = None,
        artifact_root: str | Path | None = None,
    ) -> None:
        self.stream = stream
        self.seed = int(seed)
        self.checkpoint_dir = Path(checkpoint_dir) if checkpoint_dir is not None else None
        self.artifact_root = Path(artifact_root) if artifact_root is not None else None
        self.started = -1  # last bucket whose start fired
        self.ended = -1  # last bucket whose end fired
        self.current_epoch = 0

    @staticmethod
    def find(trainer: pl.Trainer) -> StreamDispatcher:
        for cb in trainer.callbacks:
            if isinstance(cb, StreamDispatcher):
                return cb
        raise RuntimeError("no StreamDispatcher among the trainer's callbacks")

    @staticmethod
    def receivers(trainer: pl.Trainer) -> list[StreamCallback]:
        cbs = [cb for cb in trainer.callbacks if isinstance(cb, StreamCallback)]
        return sorted(cbs, key=lambda cb: cb.order)  # stable: list order within a level

    @staticmethod
    def strategies(trainer: pl.Trainer) -> list[Strategy]:
        return [cb for cb in trainer.callbacks if isinstance(cb, Strategy)]

    def position(self) -> tuple[int, int]:
        """``(bucket_index, epoch_in_bucket)`` of the epoch being trained."""
        return self.stream.position(min(self.current_epoch, self.stream.total_epochs - 1))

    def describe(self, trainer: pl.Trainer) -> str:
        """Where the run is, for error messages: bucket, its tasks, epoch in bucket and global step."""
        b, e = self.position()
        return f"{self.stream.describe_bucket(b)}, epoch {e + 1}/{self.stream.buckets[b].epochs} of the bucket, " \
               f"global step {trainer.global_step}"

    def _fire(self, trainer: pl.Trainer, event: str, bucket_index: int) -> None:
        bucket = self.stream.buckets[bucket_index]
        learner = trainer.lightning_module
        _seed_everything(derive_seed(self.seed, event, bucket_index))
        receivers = self.receivers(trainer)
        was_training = learner.training
        if event == "start":
            for cb in receivers:
                cb.on_bucket_start(trainer, learner, bucket_index, bucket)
            if self.stream.hard_boundaries:
                for cb in receivers:
                    cb.on_task_start(trainer, learner, bucket.parts[0].task, bucket_index)
        else:
            if self.stream.hard_boundaries:
                for cb in receivers:
                    cb.on_task_end(trainer, learner, bucket.parts[0].task, bucket_index)
            for cb in receivers:
                cb.on_bucket_end(trainer, learner, bucket_index, bucket)
        learner.train(was_training)

    def enter_epoch(self, trainer: pl.Trainer, epoch: int) -> dict[str, BatchSource]:
        """Fire the start of the epoch's bucket if it has not fired yet; return the strategies' batch sources."""
        self.current_epoch = epoch
        b, _ = self.stream.position(epoch)
        if self.started < b:
            self.started = b
            if trainer.is_global_zero:
                print(f"[lifelong] {self.stream.describe_bucket(b)}: start (epoch {epoch})", flush=True)
            self._fire(trainer, "start", b)
        sources: dict[str, BatchSource] = {}
        for strategy in self.strategies(trainer):
            for name, src in strategy.batch_sources(trainer.lightning_module).items():
                if name in sources:
                    raise ValueError(f"two strategies define a batch source named {name!r}")
                sources[name] = src
        return sources

    def on_train_epoch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self.current_epoch = trainer.current_epoch

    def on_train_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        epoch = trainer.current_epoch
        b, _ = self.stream.position(epoch)
        if self.stream.is_last_epoch_of_bucket(epoch) and self.ended < b:
            self.ended = b
            self._fire(trainer, "end", b)
            if self.checkpoint_dir is not None:
                trainer.save_checkpoint(self.checkpoint_dir / f"bucket-{b + 1:02d}.ckpt")

    def state_dict(self) -> dict[str, Any]:
        return {"started": self.started, "ended": self.ended, "num_buckets": self.stream.num_buckets}

    def load_state_dict(self, state_dict: Mapping[str, Any]) -> None:
        if state_dict.get("num_buckets", self.stream.num_buckets) != self.stream.num_buckets:
            raise ValueError(
                f"checkpoint is from a stream of {state_dict['num_buckets']} buckets, this run has "
                f"{self.stream.num_buckets}"
            )
        self.started = int(state_dict["started"])
        self.ended = int(state_dict["ended"])
