"""Single-task reference runs for forward transfer (Continual World's definition, thesis section 2.5.2).

``s_i^ref`` is the success on task ``i`` of the same learner trained from scratch on that task alone, with the same
preset (epochs, batch size, learning rate, demonstrations) and seed, and the benchmark's one-hot size. Each result
is cached as JSON under a key of task, preset, seed and a hash of every setting that changes it, so ``lifelong.fit``
reports ``forward_transfer`` whenever all of a benchmark's references exist (and says what is missing otherwise).

An argparse shell over :func:`lifelong.run.train_reference`, which with the cache's lookup
(:func:`lifelong.run.load_reference`) lives in :mod:`lifelong.run`.

Usage::

    python -m lifelong.reference --benchmark cw10 --preset small [--seed 1] [--tasks a,b] [--set key=value]
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from configs import RunFolder, to_dict
from configs.cli import CommandParser
from configs.kernel import run_command
from lifelong.config import PRESET_NAMES
from lifelong.run import (
    benchmark_of,
    config_from_options,
    load_reference,
    reference_key,
    reference_path,
    reference_root,
    train_reference,
)

__all__ = ["load_reference", "main", "reference_key", "reference_path", "reference_root", "train_reference"]


def main(argv: Sequence[str] | None = None) -> int:
    p = CommandParser(
        prog="python -m lifelong.reference", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Single-task reference runs for forward transfer (cached): each task of the stream trained "
                    "alone with the same preset and seed. Tasks already cached are skipped.",
        epilog="examples:\n"
               "  python -m lifelong.reference --benchmark cw10 --preset small --seed 1\n"
               "  python -m lifelong.reference --tasks hammer,push-wall --preset smoke --run-root runs/ref\n"
               "  python -m lifelong.reference --benchmark cw10 --preset small --set trainer.threads=1")
    p.add_argument("--benchmark", default=None, help="cw10, cw20, bb10 (default cw10); not with --tasks")
    p.add_argument("--tasks", default=None, help="comma-separated Meta-World tasks (custom stream), instead of "
                                                 "--benchmark")
    p.add_argument("--preset", default=None, help=f"size preset: {', '.join(PRESET_NAMES)} (default small)")
    p.add_argument("--seed", type=int, default=None, help="run seed (one)")
    p.add_argument("--run-root", default="runs/reference",
                   help="where the reference runs' folders go (default runs/reference)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key of every reference run, as lifelong.fit's --set (repeatable)")
    args = p.parse_args(argv)

    def body() -> int:
        cfg = config_from_options(strategy="finetune", benchmark=args.benchmark, tasks=args.tasks,
                                  preset=args.preset, seed=args.seed, overrides=args.set)
        names = list(benchmark_of(cfg).tasks)
        for k, name in enumerate(names):
            path = reference_path(cfg, name, len(names))
            if path.is_file():
                print(f"[lifelong.reference] {name}: cached at {path}", flush=True)
                continue
            folder = Path(args.run_root) / reference_key(cfg, name, len(names))
            exists = (folder / RunFolder.CONFIG).is_file()
            run = RunFolder.open(folder) if exists else RunFolder.create(folder, prefix="")
            run.save_config(to_dict(cfg))
            rate = train_reference(cfg, names, k, run=run)
            print(f"[lifelong.reference] {name}: success {rate:.3f} -> {path}", flush=True)
        return 0

    return run_command("lifelong.reference", body)


if __name__ == "__main__":
    raise SystemExit(main())
