"""One training step of the Memory Gym model in 32-bit against bfloat16 autocast, measured in one run.

The model is a ``small`` one (d_model 128, 2 layers, 2 heads, ff 512) with ``--task``'s embedder: Mortar Mayhem's
Nature CNN on 42x42 frames (the default) or LTMB's Minigrid embedder on 7x7 views (``--task hallway``), trained on a
batch of ``--batch`` episodes of ``--steps`` steps (random observations and actions: the cost does not depend on
their values). Each repeat times a forward and backward pass of the whole model, of the embedder alone (on the
batch's observations) and of the Transformer layers alone, first in float32, then under ``torch.autocast(bfloat16)``,
which is what ``trainer.precision: bf16-mixed`` does. It reports the best of ``--repeats`` for each and the ratio
32-bit / bf16 (above 1: bf16 is faster). bf16 pays off only where the CPU has native bfloat16 (AVX512-BF16 or
AMX); elsewhere it is emulated and slower.

Usage::

    python benchmarks/memory_precision_speed.py               # 1 thread, batch 64 x 118 steps (the preset's)
    python benchmarks/memory_precision_speed.py --task hallway  # batch 64 x 46 steps (Hallway small's longest)
    python benchmarks/memory_precision_speed.py --threads 2 --repeats 5
"""

from __future__ import annotations

import argparse
import time

import torch

from memory.model import build_model


def best_time(fn, repeats: int) -> float:
    """The fastest of ``repeats`` calls of ``fn`` after one warm-up call, in seconds."""
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def main(argv: list[str] | None = None) -> dict[str, float]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=int, default=64, help="episodes per batch (default 64, the preset's)")
    p.add_argument("--task", choices=["mortar-mayhem", "hallway"], default="mortar-mayhem",
                   help="the embedder: Nature CNN at 42x42 (mortar-mayhem) or Minigrid (hallway)")
    p.add_argument("--steps", type=int, default=None,
                   help="steps per episode (default: 118 for mortar-mayhem, 10 commands; 46 for hallway, the longest "
                        "episode of Hallway small, to which a batch is padded)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    p.add_argument("--repeats", type=int, default=3, help="timed repeats; the best is reported (default 3)")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    grid = args.task == "hallway"
    B, T = args.batch, args.steps or (46 if grid else 118)
    shape, actions_n = ((7, 7, 3), 7) if grid else ((42, 42, 3), 4)
    model = build_model("minigrid" if grid else "nature", num_actions=actions_n, obs_shape=shape, d_model=128,
                        n_layers=2, n_heads=2, d_ff=512, dropout=0.0, max_steps=T + 1)
    obs = torch.randint(0, 3 if grid else 256, (B, T, *shape), dtype=torch.uint8)
    actions = torch.randint(0, actions_n, (B, T))
    lengths = torch.full((B,), T)
    frames = obs.reshape(-1, *shape)
    tokens = torch.randn(B, 2 * T, 128, requires_grad=True)

    def full() -> None:
        model.zero_grad()
        model(obs, actions, lengths).float().sum().backward()

    def embed() -> None:
        model.zero_grad()
        model.obs_embedder(frames).float().sum().backward()

    def layers() -> None:
        model.zero_grad()
        y = tokens
        for layer in model.layers:
            y = layer(y)
        y.float().sum().backward()

    native = torch.ops.mkldnn._is_mkldnn_bf16_supported()
    out: dict[str, float] = {}
    for name, fn in (("step", full), ("embedder", embed), ("transformer", layers)):
        fp32 = best_time(fn, args.repeats)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            bf16 = best_time(fn, args.repeats)
        out[name] = fp32 / bf16
        print(f"{name:12s} float32 {fp32:.3f} s, bf16 autocast {bf16:.3f} s: ratio {fp32 / bf16:.2f}x")
    print(f"{args.task}: batch {B} x {T} steps, {args.threads} thread(s), native bfloat16 on this CPU: {native}")
    return out


if __name__ == "__main__":
    main()
