"""Training throughput of the memory LightningModule against a raw PyTorch loop, measured in one run.

Both paths train the same :class:`memory.module.MemoryImitation` (same model, same imitation + AttentionTuner
loss, fused Adam, gradient-norm clipping as in the ``small`` preset) on the same batches of a real LTMB dataset
(Hallway expert demonstrations made by ``memory.data.generation.generate_dataset``, collated by the dataset itself):

- ``raw``: a hand-written loop, ``for batch: loss = module.losses(batch)["total"]; backward; clip; step``;
- ``lightning``: ``pl.Trainer.fit`` over a DataLoader of the same index batches (no checkpoints, no loggers, no
  progress bar), which is the path ``python -m memory.fit`` takes.

The two alternate ``--repeats`` times from the same initial weights; the best time of each is reported as real
tokens per second (2 tokens per real step) and as the ratio lightning / raw (1.0 = no overhead).

Usage::

    python benchmarks/memory_train_speed.py                   # small preset sizes (Hallway length 10), 1 thread
    python benchmarks/memory_train_speed.py --method vanilla --batches 40 --threads 2
"""

from __future__ import annotations

import argparse
import copy
import tempfile
import time
import warnings

import lightning.pytorch as pl
import torch
from torch.utils.data import DataLoader

from memory.data.generation import generate_dataset
from memory.module import MemoryImitation

SIZES = {
    "small": dict(d_model=128, n_layers=2, n_heads=2, d_ff=512, dropout=0.0),
    "paper": dict(d_model=512, n_layers=4, n_heads=2, d_ff=2048, dropout=0.1),
}


def make_module(size: str, method: str, num_actions: int, max_steps: int) -> MemoryImitation:
    torch.manual_seed(0)
    spec = {"kind": "minigrid", "num_actions": num_actions, "max_steps": max_steps, **SIZES[size]}
    lam = 10.0 if method == "attention-tuner" else 0.0
    return MemoryImitation(model=spec, tuner={"lam": lam, "normalise": "square"}, lr=1e-3)


def raw_loop(module: MemoryImitation, ds, batches: list[list[int]], clip: float) -> float:
    opt = torch.optim.Adam(module.parameters(), lr=1e-3, fused=True)
    module.train()
    start = time.perf_counter()
    for idx in batches:
        batch = ds.collate(idx)
        loss = module.losses(batch)["total"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(module.parameters(), clip)
        opt.step()
    return time.perf_counter() - start


def lightning_fit(module: MemoryImitation, ds, batches: list[list[int]], clip: float) -> float:
    loader = DataLoader(batches, batch_size=None, collate_fn=ds.collate)
    trainer = pl.Trainer(
        max_epochs=1, accelerator="cpu", devices=1, logger=False, enable_checkpointing=False,
        enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0, limit_val_batches=0,
        gradient_clip_val=clip,
    )
    start = time.perf_counter()
    trainer.fit(module, train_dataloaders=loader)
    return time.perf_counter() - start


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--size", choices=sorted(SIZES), default="small", help="model size (default small)")
    p.add_argument("--method", choices=["attention-tuner", "vanilla"], default="attention-tuner")
    p.add_argument("--length", type=int, default=10, help="Hallway length (default 10, as in the small preset)")
    p.add_argument("--demos", type=int, default=640, help="demonstrations generated for the benchmark")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--batches", type=int, default=30, help="optimiser steps timed per path and repeat")
    p.add_argument("--repeats", type=int, default=2, help="alternate the two paths this often; best of each")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    args = p.parse_args()
    warnings.filterwarnings("ignore", message=".*(LeafSpec|litlogger|does not have many workers).*")
    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)
    with tempfile.TemporaryDirectory() as cache:
        ds = generate_dataset("hallway", n=args.demos, seed=0, env_kwargs={"length": args.length}, workers=0,
                              cache_dir=cache, progress=False)
        g = torch.Generator().manual_seed(0)
        order = torch.randperm(len(ds), generator=g).tolist()
        batches = [order[(i * args.batch_size) % len(ds):][: args.batch_size] for i in range(args.batches)]
        batches = [b for b in batches if len(b) == args.batch_size] or batches
        tokens = sum(2 * int(ds.collate(b)["length"].sum()) for b in batches)
        base = make_module(args.size, args.method, ds.num_actions, ds.max_length)
        best = {"raw": float("inf"), "lightning": float("inf")}
        for _ in range(args.repeats):
            best["raw"] = min(best["raw"], raw_loop(copy.deepcopy(base), ds, batches, 1.0))
            best["lightning"] = min(best["lightning"], lightning_fit(copy.deepcopy(base), ds, batches, 1.0))
    print(f"memory training, {args.size} model, {args.method}, Hallway length {args.length}, batch {args.batch_size}, "
          f"{len(batches)} steps, {args.threads} thread(s), best of {args.repeats}")
    for name, t in best.items():
        print(f"  {name:9s} {t:7.2f} s  {tokens / t:9.0f} real tokens/s  {len(batches) / t:6.2f} steps/s")
    print(f"  ratio lightning/raw throughput: {best['raw'] / best['lightning']:.2f}x")


if __name__ == "__main__":
    main()
