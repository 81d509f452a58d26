"""Learner training throughput: the Lightning stream path against a raw PyTorch loop on the same data and model.

Both train the 4 x 512 MLP with fused Adam on the same synthetic bucket (Meta-World shapes: 39-d observations,
10-d one-hot, 4-d actions) for the same number of epochs; the Lightning path runs the real pieces (StreamDispatcher,
StreamDataModule with per-epoch reload, EpochBatches, NaNGuard, EpochSeed, CSV logger, per-epoch last.ckpt).

    python benchmarks/train_speed.py [--batch-size 32] [--samples 20000] [--epochs 2]
"""

from __future__ import annotations

import argparse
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
from envs.metaworld import BucketPart
from lifelong.data import ACTION, OBS, TASK, TRAJECTORY, StreamDataModule
from lifelong.learner import Learner, make_adam
from lifelong.strategy import StreamDispatcher
from lifelong.stream import Stream, StreamBucket


def synthetic(n: int, num_tasks: int) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    return TensorDict({OBS: torch.randn(n, 39, generator=g), ACTION: torch.randn(n, 4, generator=g),
                       TASK: torch.zeros(n, dtype=torch.long), TRAJECTORY: torch.arange(n) % 100},
                      batch_size=[n])


def raw_loop(td: TensorDict, *, batch_size: int, epochs: int, num_tasks: int) -> float:
    torch.manual_seed(0)
    model = Learner(num_tasks=num_tasks).net
    opt = make_adam(model.parameters(), lr=1e-4, betas=(0.9, 0.999), eps=1e-8, weight_decay=0.0)
    obs, act, task = td[OBS], td[ACTION].clamp(-1, 1), td[TASK]
    n = obs.shape[0]
    t0 = time.perf_counter()
    for _ in range(epochs):
        perm = torch.randperm(n)
        for i in range(0, n, batch_size):
            idx = perm[i : i + batch_size]
            x = torch.cat([obs[idx], F.one_hot(task[idx], num_tasks).float()], -1)
            loss = F.mse_loss(model(x), act[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
    return epochs * n / (time.perf_counter() - t0)


def lightning_path(td: TensorDict, *, batch_size: int, epochs: int, num_tasks: int) -> float:
    stream = Stream(task_names=tuple(f"t{k}" for k in range(num_tasks)),
                    buckets=(StreamBucket(index=0, parts=(BucketPart(task=0, start=0.0, stop=1.0),), epochs=epochs),),
                    hard_boundaries=True)
    with tempfile.TemporaryDirectory() as tmp:
        run = RunFolder.create(tmp + "/run", prefix="")
        dispatcher = StreamDispatcher(stream, seed=0)
        dm = StreamDataModule(stream=stream, demos={0: td}, demos_per_task=100, batch_size=batch_size, seed=0,
                              events=dispatcher)
        torch.manual_seed(0)
        learner = Learner(num_tasks=num_tasks)
        trainer = pl.Trainer(
            max_epochs=epochs, reload_dataloaders_every_n_epochs=1, accelerator="cpu", devices=1,
            logger=make_loggers(run), enable_progress_bar=False, enable_model_summary=False, log_every_n_steps=50,
            callbacks=[EpochSeed(0), NaNGuard(), dispatcher, last_checkpoint_callback(run.checkpoints)],
            plugins=[AtomicCheckpointIO()], num_sanity_val_steps=0, limit_val_batches=0,
        )
        t0 = time.perf_counter()
        trainer.fit(learner, datamodule=dm)
        return epochs * td.shape[0] / (time.perf_counter() - t0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--samples", type=int, default=20000)
    p.add_argument("--epochs", type=int, default=2)
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    p.add_argument("--repeats", type=int, default=2, help="alternate the two paths this often; best of each")
    args = p.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)  # as lifelong.fit does (denormal Adam moments are 10-15x slower)
    warnings.filterwarnings("ignore")
    td = synthetic(args.samples, 10)
    kw = dict(batch_size=args.batch_size, epochs=args.epochs, num_tasks=10)
    raw_loop(td, batch_size=args.batch_size, epochs=1, num_tasks=10)  # warm-up
    raw = light = 0.0
    for _ in range(args.repeats):  # alternate so that a noisy neighbour hurts both paths alike
        raw = max(raw, raw_loop(td, **kw))
        light = max(light, lightning_path(td, **kw))
    print(f"batch {args.batch_size}, {torch.get_num_threads()} threads: raw PyTorch {raw:,.0f} samples/s, "
          f"Lightning stream path {light:,.0f} samples/s, ratio {light / raw:.2f}")


if __name__ == "__main__":
    main()
