"""What keeps the learner's step cheap: no host sync in a training step except at the logging cadence, several
optimizer steps per Lightning batch giving bit-identical weights to one step per batch, batches that are the same
whichever way they are served, and old checkpoints resuming at their step."""

from __future__ import annotations

import contextlib
from pathlib import Path

import lightning.pytorch as pl
import pytest
import torch
from tensordict import TensorDict

from callbacks.checkpoint import AtomicCheckpointIO, last_checkpoint_callback
from callbacks.guards import EpochSeed, NaNGuard, NonFiniteLossError
from configs import RunFolder, make_loggers
from configs.keys import ACTION, OBS, TASK, TRAJECTORY
from envs.metaworld import BucketPart
from lifelong.data import BatchSource, EpochBatches, StreamDataModule
from lifelong.learner import Learner
from lifelong.strategy import Strategy, StreamDispatcher
from lifelong.stream import Stream, StreamBucket

# Tensor methods that make the host wait for the device (on a GPU) or read a value into Python.
SYNCS = ("item", "tolist", "cpu", "numpy", "__bool__", "__float__", "__int__", "__index__")


def _data(n: int, task: int, seed: int) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict({OBS: torch.randn(n, 39, generator=g), ACTION: torch.rand(n, 4, generator=g) * 2 - 1,
                       TASK: torch.full((n,), task), TRAJECTORY: torch.arange(n) // 10}, batch_size=[n])


class Replay(Strategy):
    """A fixed batch source of weight 0.5 and a loss term: the pieces a replay strategy adds to every step."""

    name = "replay-probe"

    def batch_sources(self, learner):
        return {"replay": BatchSource.from_tensordict(_data(37, 1, 5), weight=0.5)}

    def loss_terms(self, learner, batch):
        return {"probe": 1e-3 * sum((p ** 2).sum() for p in learner.net[0].parameters())}


class SyncCounter(pl.Callback):
    """Counts host syncs per global step while a batch is in flight, split into those inside
    ``Learner.training_step`` and those in the other per-batch code (callbacks' batch hooks)."""

    accepts_step_chunks = True  # counting must not change how the steps are served

    def __init__(self) -> None:
        self.in_step: dict[int, int] = {}
        self.in_hooks: dict[int, int] = {}
        self._trainer = None
        self._where: str | None = None
        self._patches: contextlib.ExitStack | None = None

    def on_train_start(self, trainer, pl_module):
        self._trainer = trainer
        original = pl_module.training_step

        def training_step(*args, **kwargs):
            self._where = "step"
            try:
                return original(*args, **kwargs)
            finally:
                self._where = "hooks"

        pl_module.training_step = training_step
        self._patches = contextlib.ExitStack()
        for name in SYNCS:
            self._patches.enter_context(_patched(torch.Tensor, name, self._count))

    def _count(self) -> None:
        if self._where is not None:
            table = self.in_step if self._where == "step" else self.in_hooks
            g = self._trainer.global_step
            table[g] = table.get(g, 0) + 1

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self._where = "hooks"

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        self._where = None

    def on_train_end(self, trainer, pl_module):
        self._patches.close()


@contextlib.contextmanager
def _patched(cls, name, count):
    own, original = cls.__dict__.get(name), getattr(cls, name)

    def wrapper(self, *args, **kwargs):
        count()
        return original(self, *args, **kwargs)

    setattr(cls, name, wrapper)
    try:
        yield
    finally:
        if own is None:
            delattr(cls, name)
        else:
            setattr(cls, name, own)


def _fit(tmp_path: Path, *, steps_per_batch: int, epochs: int = 2, log_every: int = 5, lr: float = 1e-3,
         extra: tuple = (), ckpt: str | None = None, name: str = "run"):
    stream = Stream(task_names=("t0", "t1"), hard_boundaries=True, buckets=tuple(
        StreamBucket(index=k, parts=(BucketPart(task=k, start=0.0, stop=1.0),), epochs=epochs) for k in range(2)))
    run = RunFolder(tmp_path / name) if (tmp_path / name).exists() else RunFolder.create(tmp_path / name, prefix="")
    dispatcher = StreamDispatcher(stream, seed=0, checkpoint_dir=run.checkpoints)
    dm = StreamDataModule(stream=stream, demos={0: _data(150, 0, 0), 1: _data(120, 1, 1)}, demos_per_task=15,
                          batch_size=8, seed=0, events=dispatcher)
    torch.manual_seed(0)
    learner = Learner(num_tasks=2, hidden=16, layers=2, lr=lr, log_every_n_steps=log_every,
                      steps_per_batch=steps_per_batch)
    trainer = pl.Trainer(
        max_epochs=stream.total_epochs, reload_dataloaders_every_n_epochs=1, accelerator="cpu", devices=1,
        logger=make_loggers(run), enable_progress_bar=False, enable_model_summary=False,
        log_every_n_steps=log_every, num_sanity_val_steps=0, limit_val_batches=0,
        callbacks=[EpochSeed(0), NaNGuard(describe=dispatcher.describe), dispatcher, Replay(), *extra,
                   last_checkpoint_callback(run.checkpoints)],
        plugins=[AtomicCheckpointIO()],
    )
    trainer.fit(learner, datamodule=dm, ckpt_path=ckpt)
    return trainer, learner, run


@pytest.mark.parametrize("steps_per_batch", [1, 8])
def test_no_host_sync_in_a_training_step_except_at_the_logging_cadence(tmp_path, steps_per_batch):
    counter = SyncCounter()
    trainer, learner, _ = _fit(tmp_path, steps_per_batch=steps_per_batch, extra=(counter,))
    assert learner.steps_per_loader_batch(trainer) == steps_per_batch
    steps, n = trainer.global_step, 5
    assert steps > 4 * n
    cadence = {g for g in range(steps) if (g + 1) % n == 0}
    # In the step: the logged values only (bc, probe, total), exactly at the cadence.
    assert counter.in_step == {g: 3 for g in cadence}
    # Around it (the NaN guard): one read of its flag per cadence crossing at most.
    assert sum(counter.in_hooks.values()) <= len(cadence) + 1
    assert all(count == 1 for count in counter.in_hooks.values())


def test_steps_batched_per_lightning_batch_give_the_same_weights_and_logs(tmp_path):
    _, one, run_one = _fit(tmp_path, steps_per_batch=1, name="one")
    _, many, run_many = _fit(tmp_path, steps_per_batch=8, name="many")
    for (k, a), (_, b) in zip(one.state_dict().items(), many.state_dict().items()):
        assert torch.equal(a, b), k
    logs = [(r.path / "logs" / "csv" / "metrics.csv").read_text() for r in (run_one, run_many)]
    assert logs[0] == logs[1]


class PerStep(pl.Callback):
    def __init__(self) -> None:
        self.calls = 0

    def on_before_optimizer_step(self, trainer, pl_module, optimizer):
        self.calls += 1


def test_a_callback_on_every_step_gets_every_step(tmp_path):
    probe = PerStep()
    trainer, learner, _ = _fit(tmp_path, steps_per_batch=8, extra=(probe,))
    assert learner.steps_per_loader_batch(trainer) == 1
    assert probe.calls == trainer.global_step > 0


def test_a_non_finite_loss_stops_the_run_before_a_checkpoint_holds_it(tmp_path):
    with pytest.raises(NonFiniteLossError, match=r"NaN or infinite in steps? .*bucket 1/2"):
        _fit(tmp_path, steps_per_batch=8, lr=float("inf"))
    assert not (tmp_path / "run" / "checkpoints" / "last.ckpt").exists()


@pytest.mark.parametrize("world_size", [1, 2])
def test_chunks_hold_the_same_batches_in_the_same_order(world_size):
    current, sources = _data(101, 0, 0), {"b": BatchSource.from_tensordict(_data(23, 1, 1), weight=0.25),
                                          "a": BatchSource.from_tensordict(_data(40, 2, 2), weight=0.5)}
    for rank in range(world_size):
        kw = dict(batch_size=16, seed=3, rank=rank, world_size=world_size)
        single = list(EpochBatches(current, sources, **kw))
        chunks = list(EpochBatches(current, sources, steps_per_batch=3, **kw))
        assert len(chunks) == len(EpochBatches(current, sources, steps_per_batch=3, **kw)) == -(-len(single) // 3)
        flat = [b for chunk in chunks for b in chunk]
        assert len(flat) == len(single)
        plans = EpochBatches(current, sources, **kw).plan()
        for k, (a, b) in enumerate(zip(single, flat)):
            assert torch.equal(a[OBS], b[OBS]) and torch.equal(a[TASK], b[TASK])
            # the rows of batch k: its current rows, then source "a", then source "b" (sorted by name)
            p = plans[(rank + k * world_size) % len(plans)]
            expect = torch.cat([current[p["current"]][OBS], sources["a"].take(p["a"])[OBS],
                                sources["b"].take(p["b"])[OBS]])
            assert torch.equal(a[OBS], expect)


def test_a_checkpoint_of_the_automatic_loop_resumes_at_its_step():
    learner = Learner(num_tasks=2, hidden=8, layers=1)
    step = {"total": {"ready": 42, "completed": 42}, "current": {"ready": 38, "completed": 38}}
    ckpt = {"loops": {"fit_loop": {
        "epoch_loop.automatic_optimization.optim_progress": {"optimizer": {"step": step}},
        "epoch_loop.manual_optimization.optim_step_progress": {"total": {"ready": 0, "completed": 0},
                                                               "current": {"ready": 0, "completed": 0}}}}}
    learner.on_load_checkpoint(ckpt)
    assert ckpt["loops"]["fit_loop"]["epoch_loop.manual_optimization.optim_step_progress"] == step
