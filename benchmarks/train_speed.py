"""Learner training throughput: the Lightning stream path against a raw PyTorch loop on the same data and model.

Both train the 4 x 512 MLP with fused Adam on the same synthetic bucket (Meta-World shapes: 39-d observations,
10-d one-hot, 4-d actions) for the same number of epochs; the Lightning path runs the real pieces (StreamDispatcher,
StreamDataModule with per-epoch reload, EpochBatches, NaNGuard, EpochSeed, CSV logger, per-epoch last.ckpt). It is
measured with the learner's default ``steps_per_batch`` (several optimizer steps per Lightning batch) and with one
step per Lightning batch (every step through Lightning's hooks, as a run with a per-step strategy hook gets it).

The raw loop runs interleaved with the Lightning path, on a model and data of its own: after every Lightning batch
of k steps a callback runs k raw steps and times them, and the Lightning path's time is the fit's time less those.
So both see the same machine load to within one batch, which on a shared machine matters more than anything else.
Times are wall clock and this process' CPU time (which leaves out the waits for a core a busy neighbour causes).

    python benchmarks/train_speed.py [--batch-size 32] [--samples 20000] [--epochs 2] [--repeats 2] [--threads 1]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
import warnings

import lightning.pytorch as pl
import torch
import torch.nn.functional as F
from tensordict import TensorDict

from callbacks.checkpoint import AtomicCheckpointIO, last_checkpoint_callback
from callbacks.guards import EpochSeed, NaNGuard
from configs import RunFolder, make_loggers
from configs.keys import ACTION, OBS, TASK, TRAJECTORY
from envs.metaworld import BucketPart
from lifelong.data import StreamDataModule
from lifelong.learner import Learner, make_adam
from lifelong.strategy import StreamDispatcher
from lifelong.stream import Stream, StreamBucket


def synthetic(n: int, num_tasks: int) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    return TensorDict({OBS: torch.randn(n, 39, generator=g), ACTION: torch.randn(n, 4, generator=g),
                       TASK: torch.zeros(n, dtype=torch.long), TRAJECTORY: torch.arange(n) % 100},
                      batch_size=[n])


def _clocks() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


class RawLoop:
    """The plain PyTorch loop, one step per call: shuffled batches of the same data, the same MLP and Adam."""

    def __init__(self, td: TensorDict, *, batch_size: int, num_tasks: int) -> None:
        torch.manual_seed(0)
        self.model = Learner(num_tasks=num_tasks).net
        self.opt = make_adam(self.model.parameters(), lr=1e-4, betas=(0.9, 0.999), eps=1e-8, weight_decay=0.0)
        self.obs, self.act, self.task = td[OBS], td[ACTION].clamp(-1, 1), td[TASK]
        self.batch_size, self.num_tasks = batch_size, num_tasks
        self.perm, self.i = torch.randperm(len(self.obs)), 0

    def step(self) -> None:
        if self.i >= len(self.perm):
            self.perm, self.i = torch.randperm(len(self.obs)), 0
        idx = self.perm[self.i : self.i + self.batch_size]
        self.i += self.batch_size
        x = torch.cat([self.obs[idx], F.one_hot(self.task[idx], self.num_tasks).float()], -1)
        loss = F.mse_loss(self.model(x), self.act[idx])
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()


class Alongside(pl.Callback):
    """After every Lightning batch, as many raw steps as the batch held, timed on their own."""

    accepts_step_chunks = True  # must not change how the learner's steps are served

    def __init__(self, raw: RawLoop) -> None:
        self.raw, self.steps, self.wall, self.cpu = raw, 0, 0.0, 0.0

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        k = len(batch) if isinstance(batch, list) else 1
        t0, c0 = _clocks()
        for _ in range(k):
            self.raw.step()
        t1, c1 = _clocks()
        self.steps, self.wall, self.cpu = self.steps + k, self.wall + t1 - t0, self.cpu + c1 - c0


def measure(td: TensorDict, *, batch_size: int, epochs: int, num_tasks: int,
            steps_per_batch: int | None = None) -> dict[str, float]:
    """Samples per second (wall and CPU) of the Lightning path and of the raw loop run alongside it."""
    stream = Stream(task_names=tuple(f"t{k}" for k in range(num_tasks)),
                    buckets=(StreamBucket(index=0, parts=(BucketPart(task=0, start=0.0, stop=1.0),), epochs=epochs),),
                    hard_boundaries=True)
    raw = Alongside(RawLoop(td, batch_size=batch_size, num_tasks=num_tasks))
    with tempfile.TemporaryDirectory() as tmp:
        run = RunFolder.create(tmp + "/run", prefix="")
        dispatcher = StreamDispatcher(stream, seed=0)
        dm = StreamDataModule(stream=stream, demos={0: td}, demos_per_task=100, batch_size=batch_size, seed=0,
                              events=dispatcher)
        torch.manual_seed(0)
        learner = Learner(num_tasks=num_tasks, **({} if steps_per_batch is None else
                                                    {"steps_per_batch": steps_per_batch}))
        trainer = pl.Trainer(
            max_epochs=epochs, reload_dataloaders_every_n_epochs=1, accelerator="cpu", devices=1,
            logger=make_loggers(run), enable_progress_bar=False, enable_model_summary=False, log_every_n_steps=50,
            callbacks=[EpochSeed(0), NaNGuard(), dispatcher, raw, last_checkpoint_callback(run.checkpoints)],
            plugins=[AtomicCheckpointIO()], num_sanity_val_steps=0, limit_val_batches=0,
        )
        t0, c0 = _clocks()
        trainer.fit(learner, datamodule=dm)
        t1, c1 = _clocks()
    samples = trainer.global_step * batch_size
    return {"wall": samples / (t1 - t0 - raw.wall), "cpu": samples / (c1 - c0 - raw.cpu),
            "raw_wall": raw.steps * batch_size / raw.wall, "raw_cpu": raw.steps * batch_size / raw.cpu}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--samples", type=int, default=20000)
    p.add_argument("--epochs", type=int, default=2)
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    p.add_argument("--repeats", type=int, default=2, help="fits per Lightning variant, alternated; best of each")
    args = p.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)  # as lifelong.fit does (denormal Adam moments are 10-15x slower)
    warnings.filterwarnings("ignore")
    td = synthetic(args.samples, 10)
    kw = dict(batch_size=args.batch_size, epochs=args.epochs, num_tasks=10)
    default = Learner(num_tasks=1, hidden=1).hparams.steps_per_batch
    variants = {f"{default} steps per Lightning batch": None, "1 step per Lightning batch": 1}
    load = os.getloadavg()[0]
    best: dict[str, dict[str, float]] = {}
    for _ in range(args.repeats):
        for name, k in variants.items():
            r = measure(td, steps_per_batch=k, **kw)
            ratio = {"wall": r["wall"] / r["raw_wall"], "cpu": r["cpu"] / r["raw_cpu"]}
            if name not in best or ratio["cpu"] > best[name]["ratio_cpu"]:
                best[name] = {**r, "ratio_wall": ratio["wall"], "ratio_cpu": ratio["cpu"]}
    print(f"batch {args.batch_size}, {torch.get_num_threads()} threads, {args.samples} samples x {args.epochs} epochs, "
          f"best of {args.repeats}; load average {load:.1f} before, {os.getloadavg()[0]:.1f} after, "
          f"{os.cpu_count()} cores")
    for name, r in best.items():
        print(f"  Lightning, {name:27s} {r['wall']:7,.0f} samples/s against raw {r['raw_wall']:7,.0f}: "
              f"ratio {r['ratio_wall']:.2f} wall, {r['ratio_cpu']:.2f} CPU time")


if __name__ == "__main__":
    main()
