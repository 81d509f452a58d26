"""The Nature CNN (Memory Gym's frame encoder) forward and backward per frame, at 42x42 and 84x84, in one run.

Variants, each timed on the same batch of random uint8 frames as the model gets them (HWC), alternated ``--rounds``
times and the best of each kept:

- ``float32``: the frames as they come (``memory_format="input"``);
- ``float32 NCHW``: the frames made contiguous channels-first before the first convolution;
- ``float32 channels_last``: the frames and the convolution weights in channels-last order;
- ``bf16 autocast``, ``bf16 autocast channels_last``: the same under ``torch.autocast(bfloat16)``
  (``trainer.precision: bf16-mixed``);
- ``compiled`` (with ``--compile``): ``torch.compile`` of the ``float32`` variant (its compile time is printed).

It prints microseconds per frame (forward + backward, gradients of the weights as in training) and each variant's
ratio to ``float32`` at the same frame size (above 1: faster), and the cost of 84x84 against 42x42.

Usage::

    python benchmarks/cnn_speed.py [--frames 512] [--threads 1] [--rounds 3] [--compile]
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable

import torch
from memory_precision_speed import best_time  # the sibling script's timer (benchmarks/ is on sys.path when run)

from memory.embedders import NatureCNN


def step_fn(model: NatureCNN, frames: torch.Tensor, *, autocast: bool) -> Callable[[], None]:
    def step() -> None:
        model.zero_grad(set_to_none=True)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
            out = model(frames)
        out.float().sum().backward()

    return step


def variants(size: int, d_model: int, frames: torch.Tensor, compile_: bool) -> dict[str, Callable[[], None]]:
    out = {}
    for name, fmt, autocast in (("float32", "input", False), ("float32 NCHW", "contiguous", False),
                                ("float32 channels_last", "channels_last", False), ("bf16 autocast", "input", True),
                                ("bf16 autocast channels_last", "channels_last", True)):
        torch.manual_seed(0)
        out[name] = step_fn(NatureCNN(d_model, frame_size=size, memory_format=fmt), frames, autocast=autocast)
    if compile_:
        torch.manual_seed(0)
        model = NatureCNN(d_model, frame_size=size, memory_format="input")
        compiled = torch.compile(model)
        start = time.perf_counter()
        step_fn(compiled, frames, autocast=False)()
        print(f"  torch.compile at {size}x{size}: first call {time.perf_counter() - start:.1f} s")
        out["float32 compiled"] = step_fn(compiled, frames, autocast=False)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                epilog=__doc__.split("\n\n", 1)[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=512, help="frames per forward/backward (default 512)")
    p.add_argument("--d-model", type=int, default=128, help="output width (the small presets' 128; paper 512)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--repeats", type=int, default=2, help="timed calls per variant and round")
    p.add_argument("--compile", action="store_true", help="also time torch.compile (needs a C++ compiler)")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    load = os.getloadavg()[0]
    g = torch.Generator().manual_seed(0)
    table: dict[int, dict[str, float]] = {}
    for size in (42, 84):
        frames = torch.randint(0, 256, (args.frames, size, size, 3), dtype=torch.uint8, generator=g)
        fns = variants(size, args.d_model, frames, args.compile)
        best = {k: float("inf") for k in fns}
        for _ in range(args.rounds):  # alternate so that a busy neighbour slows every variant alike
            for k, fn in fns.items():
                best[k] = min(best[k], best_time(fn, args.repeats))
        table[size] = {k: v / args.frames * 1e6 for k, v in best.items()}
    print(f"{args.frames} frames, d_model {args.d_model}, {args.threads} thread(s), best of {args.rounds} rounds; "
          f"load average {load:.1f} before, {os.getloadavg()[0]:.1f} after, {os.cpu_count()} cores; native bf16: "
          f"{torch.ops.mkldnn._is_mkldnn_bf16_supported()}")
    for size, row in table.items():
        print(f"{size}x{size}: microseconds per frame, forward + backward (ratio to float32, above 1 is faster)")
        for k, us in row.items():
            print(f"  {k:28s} {us:8.1f}   {row['float32'] / us:5.2f}x")
    for k in table[42]:
        print(f"84x84 / 42x42, {k:28s} {table[84][k] / table[42][k]:5.2f}x the time")


if __name__ == "__main__":
    main()
