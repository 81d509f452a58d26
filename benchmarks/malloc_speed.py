"""A memory training step with freed memory kept in the heap against glibc's default, measured in one run.

``configs.kernel.keep_freed_memory`` (applied by every run unless ``LONGHORIZON_MALLOC=default``) stops glibc from
serving each allocation above 32 MB with a fresh ``mmap`` that is unmapped when freed. This script trains the
``small`` preset's model of a memory task (Mystery Path by default: the Nature CNN on 84x84 frames) on batches of
its real expert demonstrations, in child processes that alternate between the two settings ``--rounds`` times, and
reports each setting's best seconds per step (in the precision a run takes on this machine, ``precision: auto``),
the CPU seconds it spent in the kernel (``sys``) and in user space, the child's peak resident memory (what keeping
costs in memory), and the ratio default / keep (above 1: keeping is faster). Every child trains the same steps
from the same weights, and prints the last step's loss: it is the same under both settings (only where memory comes
from changes).

Usage::

    python benchmarks/malloc_speed.py                        # Mystery Path, 160 demonstrations, 1 thread
    python benchmarks/malloc_speed.py --task searing-spotlights --steps 6 --rounds 3 --json out.json
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SETTINGS = ("default", "keep")


def _config(task: str, n: int, cache: str):
    from memory.config import build_config

    return build_config(task=task, method="attention-tuner", preset="small",
                        overrides=[f"data.n={n}", f"data.cache_dir={cache}", "data.workers=0"])


def child(args: argparse.Namespace) -> dict:
    """Train ``args.steps`` steps (after one untimed) in this process and return the timings."""
    import torch

    from configs.kernel import prepare_process
    from configs.keys import LENGTH
    from memory.run import build_module, prepare_data

    prepare_process(args.threads)  # applies LONGHORIZON_MALLOC as a run does
    cfg = _config(args.task, args.n, args.cache)
    bf16 = cfg.trainer.precision == "bf16-mixed"  # precision auto, resolved for this machine as a run resolves it
    ds, _, _ = prepare_data(cfg, progress=False)
    torch.manual_seed(0)
    module = build_module(cfg, ds, max_steps=max(ds.max_length, 1))  # the model and loss a run trains
    optimiser = torch.optim.Adam(module.parameters(), lr=cfg.train.lr)
    order = torch.randperm(len(ds), generator=torch.Generator().manual_seed(0))
    batches = [order.roll(-i * cfg.train.batch_size)[:cfg.train.batch_size] for i in range(args.steps + 1)]
    frames = 0
    for i, index in enumerate(batches):
        if i == 1:  # the first step is untimed: it grows the heap and warms the kernels up
            usage, started = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
        batch = ds.collate(index)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            loss = module.losses(batch)["total"]
        loss.backward()
        torch.nn.utils.clip_grad_norm_(module.parameters(), cfg.train.gradient_clip_val or 1.0)
        optimiser.step()
        optimiser.zero_grad(set_to_none=True)
        if i:
            frames += int(batch[LENGTH].sum())
    wall = time.perf_counter() - started
    after = resource.getrusage(resource.RUSAGE_SELF)
    return {"seconds_per_step": wall / args.steps, "sys_per_step": (after.ru_stime - usage.ru_stime) / args.steps,
            "peak_resident_mb": after.ru_maxrss / 1024,  # kilobytes on Linux
            "user_per_step": (after.ru_utime - usage.ru_utime) / args.steps, "frames_per_step": frames / args.steps,
            "last_loss": float(loss), "precision": cfg.trainer.precision}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="mystery-path", help="a memory task (its small preset's model and frames)")
    p.add_argument("--n", type=int, default=160, help="expert demonstrations to generate (cached)")
    p.add_argument("--steps", type=int, default=5, help="timed training steps per child")
    p.add_argument("--rounds", type=int, default=2, help="children per setting, alternated")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--cache", default=None, help="demonstration cache (default: a temporary folder)")
    p.add_argument("--json", default=None, help="also write the results here")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        print(json.dumps(child(args)))
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        args.cache = args.cache or tmp
        from memory.run import prepare_data

        prepare_data(_config(args.task, args.n, args.cache), progress=False)  # once, before any child times
        runs: dict[str, list[dict]] = {s: [] for s in SETTINGS}
        for _ in range(args.rounds):
            for setting in SETTINGS:
                env = {**os.environ, "LONGHORIZON_MALLOC": setting}
                cmd = [sys.executable, __file__, "--child", "--task", args.task, "--n", str(args.n),
                       "--steps", str(args.steps), "--threads", str(args.threads), "--cache", args.cache]
                out = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, check=True)
                runs[setting].append(json.loads(out.stdout.strip().splitlines()[-1]))
    best = {s: min(runs[s], key=lambda r: r["seconds_per_step"]) for s in SETTINGS}
    result = {"task": args.task, "precision": best["keep"]["precision"], "threads": args.threads,
              "steps": args.steps, "rounds": args.rounds,
              "frames_per_step": best["keep"]["frames_per_step"], "best": best,
              "default_over_keep": best["default"]["seconds_per_step"] / best["keep"]["seconds_per_step"],
              "peak_resident_mb": {s: max(r["peak_resident_mb"] for r in runs[s]) for s in SETTINGS},
              "same_loss": len({r["last_loss"] for rs in runs.values() for r in rs}) == 1}
    for s in SETTINGS:
        b = best[s]
        print(f"{s:>8}: {b['seconds_per_step']:.3f} s a step (user {b['user_per_step']:.3f} s, "
              f"sys {b['sys_per_step']:.3f} s), {b['frames_per_step']:.0f} frames a step, "
              f"peak resident {result['peak_resident_mb'][s]:.0f} MB")
    print(f"{args.task}, precision {result['precision']}, {args.threads} thread(s), best of {args.rounds} rounds")
    print(f"default / keep: {result['default_over_keep']:.2f}x; the same loss in every child: {result['same_loss']}")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
