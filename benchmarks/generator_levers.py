"""Generator levers: what each implementation choice of the diffusion U-net buys, as ratios measured in one run.

Times a generator optimisation step (the real :class:`lifelong.generative.Generator`'s diffusion loss, backward,
fused Adam) and the batched DDIM sampler for each variant, the variants alternated ``--rounds`` times (best of
each), so machine load affects all of them alike:

- ``unet_mish``: ``torch`` (``F.mish``: softplus, tanh, product) against ``exp`` (one exponential,
  :class:`lifelong.generative.unet.Mish`), the same function to float32 rounding;
- with ``--compile``, also ``torch.compile`` of the denoiser (its compile time is printed apart);
- with ``--bf16``, also bfloat16 autocast (``trainer.precision: bf16-mixed``), eager and, with ``--compile``,
  compiled: faster only where the CPU computes bfloat16 natively (AVX512-BF16 or AMX).

The defaults are the ``small`` preset's generator (configs/lifelong/presets/small.yaml): widths 64-128-128-128,
batch 256, 10 DDIM steps; ``paper`` is ``--unet-dim 128 --unet-mults 1,2,4,8 --batch-size 32``.

    python benchmarks/generator_levers.py [--steps 40] [--rounds 3] [--threads 1] [--compile] [--bf16] [--json F]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from generator_speed import ints, synthetic  # noqa: E402

from configs.keys import OBS, TASK, TIMESTEP  # noqa: E402
from lifelong.generative import Generator, GeneratorConfig  # noqa: E402
from lifelong.learner import make_adam  # noqa: E402


def build(cfg: GeneratorConfig, data, args, *, compile_: bool = False) -> tuple[Generator, torch.optim.Optimizer]:
    torch.manual_seed(0)
    g = Generator(cfg, obs_dim=39, num_tasks=args.num_tasks, max_timestep=200)
    g.fit_normaliser(data[OBS])
    g.update_range(data[OBS])
    if compile_:
        g.denoiser = torch.compile(g.denoiser)
    opt = make_adam(g.denoiser.parameters(), lr=cfg.lr, betas=cfg.betas, eps=cfg.eps, weight_decay=0.0)
    return g, opt


def train_rate(g: Generator, opt, data, batch: int, steps: int, bf16: bool = False) -> float:
    gen = torch.Generator().manual_seed(0)
    idx = [torch.randint(0, data.shape[0], (batch,), generator=gen) for _ in range(steps)]
    t0 = time.perf_counter()
    for i in idx:
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            loss = g.loss(data[i])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return steps / (time.perf_counter() - t0)


def sample_rate(g: Generator, cond, bf16: bool = False) -> float:
    t0 = time.perf_counter()
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        g.sample(condition=cond, seed=0)
    return cond.shape[0] / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--unet-dim", type=int, default=64)
    p.add_argument("--unet-mults", type=ints, default=(1, 2, 2, 2))
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--num-tasks", type=int, default=10)
    p.add_argument("--steps", type=int, default=40, help="timed optimisation steps per variant and round")
    p.add_argument("--states", type=int, default=4096, help="states sampled per variant and round")
    p.add_argument("--sample-steps", type=int, default=10)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--compile", action="store_true", help="also time torch.compile of the denoiser")
    p.add_argument("--bf16", action="store_true", help="also time bfloat16 autocast (eager exp, and compiled with "
                   "--compile)")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    warnings.filterwarnings("ignore", message="denoiser width")
    data = synthetic(20_000, 39, args.num_tasks, 200)
    cond = data[: args.states].select(TIMESTEP, TASK)
    variants = {"torch": ("torch", False, False), "exp": ("exp", False, False)}
    if args.compile:
        variants["exp+compile"] = ("exp", True, False)
    if args.bf16:
        variants["exp+bf16"] = ("exp", False, True)
        if args.compile:
            variants["exp+compile+bf16"] = ("exp", True, True)
    built, compile_s = {}, {}
    for name, (mish, compiled, bf16) in variants.items():
        cfg = GeneratorConfig(unet_dim=args.unet_dim, unet_mults=args.unet_mults, batch_size=args.batch_size,
                              sampler="ddim", sample_steps=args.sample_steps, unet_mish=mish)
        built[name] = (bf16, *build(cfg, data, args, compile_=compiled))
        t0 = time.perf_counter()
        train_rate(built[name][1], built[name][2], data, args.batch_size, 3, bf16)  # warm-up (and compile)
        sample_rate(built[name][1], cond[:256], bf16)
        compile_s[name] = time.perf_counter() - t0
    best = {name: {"train": 0.0, "sample": 0.0} for name in variants}
    load = os.getloadavg()[0]
    for _ in range(args.rounds):
        for name, (bf16, g, opt) in built.items():
            best[name]["train"] = max(best[name]["train"], train_rate(g, opt, data, args.batch_size, args.steps, bf16))
            best[name]["sample"] = max(best[name]["sample"], sample_rate(g, cond, bf16))
    base = best["torch"]
    out = {"threads": args.threads, "batch_size": args.batch_size, "unet_dim": args.unet_dim,
           "unet_mults": list(args.unet_mults), "load_before": load, "load_after": os.getloadavg()[0],
           "best": best, "warmup_seconds": compile_s,
           "ratios": {name: {k: v / base[k] for k, v in b.items()} for name, b in best.items()}}
    print(f"generator U-net {args.unet_dim} x {list(args.unet_mults)}, batch {args.batch_size}, {args.threads} "
          f"thread(s), best of {args.rounds}; load average {load:.1f} before, {out['load_after']:.1f} after")
    for name, b in best.items():
        r = out["ratios"][name]
        print(f"  {name:12s} train {b['train']:7.1f} steps/s ({r['train']:.2f}x)   sample {b['sample']:8.0f} "
              f"states/s ({r['sample']:.2f}x)   warm-up {compile_s[name]:.1f} s")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
