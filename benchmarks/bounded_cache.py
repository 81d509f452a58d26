"""Rollout step time and key-value cache memory against episode length, with the full cache and with budgets.

For each episode length T of ``--lengths``, a batch of ``--batch`` episodes is stepped through
:meth:`memory.model.MemoryTransformer.step` for T steps (random Minigrid-shaped observations and actions, random
weights: what is measured is the cache, not the policy). Reported per cache: the mean time of the last
``--tail`` steps (the cost of a step once the episode is that long) and the bytes of key and value storage at the
end. With a budget both stay flat as T grows; with the full cache they grow with T. The ratios printed are the
full cache's over each budget's at the same T, measured in the same run.

Usage::

    python benchmarks/bounded_cache.py [--lengths 64,256,1024] [--tokens 16,64] [--size small] [--threads 1]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import torch

from memory.cache import CacheBudget
from memory.model import build_model

SIZES = {"small": dict(d_model=128, n_layers=2, n_heads=2, d_ff=512),  # configs/memory/presets/small.yaml
         "paper": dict(d_model=512, n_layers=4, n_heads=2, d_ff=2048)}  # the thesis' model


def cache_bytes(cache) -> int:
    return sum(t.numel() * t.element_size() for layer in cache.layers for t in (layer.k, layer.v) if t is not None)


@torch.inference_mode()
def rollout(model, T: int, batch: int, budget: CacheBudget | None, tail: int) -> tuple[float, int]:
    """Seconds per step over the last ``tail`` steps, and the cache's bytes at the end."""
    g = torch.Generator().manual_seed(0)
    obs = torch.randint(0, 3, (T, batch, 7, 7, 3), generator=g)
    actions = torch.randint(0, model.num_actions, (T, batch), generator=g)
    cache = model.init_cache(batch, max_steps=T, budget=budget)
    start = None
    for t in range(T):
        if t == T - tail:
            start = time.perf_counter()
        model.step(obs[t], cache, None if t == 0 else actions[t - 1])
    return (time.perf_counter() - start) / tail, cache_bytes(cache)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--lengths", default="64,256,1024", help="episode lengths T (steps)")
    p.add_argument("--tokens", default="16,64", help="cache budgets K (tokens), attention policy")
    p.add_argument("--size", choices=sorted(SIZES), default="small")
    p.add_argument("--batch", type=int, default=16, help="episodes stepped together")
    p.add_argument("--tail", type=int, default=32, help="steps timed at the end of each episode")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json", default=None, help="also write the rows here")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    lengths = [int(x) for x in args.lengths.split(",")]
    budgets = [None] + [CacheBudget(int(k)) for k in args.tokens.split(",")]
    torch.manual_seed(0)
    model = build_model("minigrid", num_actions=7, max_steps=max(lengths), dropout=0.0, **SIZES[args.size]).eval()
    print(f"size={args.size} {SIZES[args.size]} batch={args.batch} threads={args.threads} "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"{'T':>6} {'cache':>14} {'ms/step':>9} {'cache MB':>9} {'full/this time':>15} {'full/this memory':>17}")
    rows = []
    for T in lengths:
        measured = {}
        for budget in budgets:
            seconds, size = rollout(model, T, args.batch, budget, min(args.tail, T))
            measured[budget.label if budget else "full"] = (seconds, size)
        full_s, full_b = measured["full"]
        for name, (seconds, size) in measured.items():
            rows.append({"T": T, "cache": name, "ms_per_step": 1e3 * seconds, "cache_bytes": size,
                         "time_ratio_full": full_s / seconds, "memory_ratio_full": full_b / size})
            print(f"{T:6d} {name:>14} {1e3 * seconds:9.2f} {size / 2**20:9.2f} {full_s / seconds:15.2f} "
                  f"{full_b / size:17.1f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"size": args.size, "batch": args.batch, "threads": args.threads, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
