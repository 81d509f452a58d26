"""Single-task reference runs for forward transfer (Continual World's definition, thesis section 2.5.2).

``s_i^ref`` is the success on task ``i`` of the same learner trained from scratch on that task alone, with the same
preset (epochs, batch size, learning rate, demonstrations) and seed, and the benchmark's one-hot size. Each result
is cached as JSON under a key of task, preset, seed and a hash of every setting that changes it, so ``lifelong.fit``
reports ``forward_transfer`` whenever all of a benchmark's references exist (and says what is missing otherwise).

Usage::

    python -m lifelong.reference --benchmark cw10 --preset small [--seed 1] [--tasks a,b] [--set key=value]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from configs import RunFolder, UsageError, to_dict, write_json_atomic
from envs import cache_root
from lifelong.config import PRESET_NAMES, LifelongConfig
from lifelong.data import derive_seed
from lifelong.stream import Stream, StreamBucket


def reference_root(cfg: LifelongConfig) -> Path:
    """``eval.reference_dir`` if set, else ``$LONGHORIZON_CACHE/reference`` (beside the demonstrations), else
    ``~/.cache/longhorizon/reference``."""
    if cfg.eval.reference_dir:
        return Path(cfg.eval.reference_dir)
    return cache_root() / "reference"


# Settings that do not change a one-task reference run: where and how fast it runs, its logging cadence, and an
# optimiser reset that acts only from the second bucket.
_NOT_IN_KEY: dict[str, tuple[str, ...]] = {
    "data": ("workers", "cache_dir"),
    "eval": ("workers", "reference_dir"),
    "train": ("log_every_n_steps", "reset_optimizer"),
}


def reference_key(cfg: LifelongConfig, task: str, num_tasks: int) -> str:
    """``<task>-<preset>-seed<seed>-<hash>``; the hash covers the data, train and eval settings that change a one-task
    run, and the one-hot size."""
    settings = {"data": to_dict(cfg.data), "train": to_dict(cfg.train), "eval": to_dict(cfg.eval),
                "num_tasks": num_tasks}
    for section, keys in _NOT_IN_KEY.items():
        for k in keys:
            settings[section].pop(k, None)
    digest = hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:10]
    return f"{task}-{cfg.preset}-seed{cfg.seed}-{digest}"


def reference_path(cfg: LifelongConfig, task: str, num_tasks: int) -> Path:
    return reference_root(cfg) / f"{reference_key(cfg, task, num_tasks)}.json"


def load_reference(cfg: LifelongConfig, task_names: Sequence[str]) -> tuple[list[float] | None, str]:
    """The cached reference success of every task, or ``(None, what is missing and how to make it)``."""
    values, missing = [], []
    for task in task_names:
        path = reference_path(cfg, task, len(task_names))
        try:
            values.append(float(json.loads(path.read_text())["success"]))
        except (OSError, ValueError, KeyError):
            missing.append(task)
    if missing:
        note = (f"no single-task reference for {', '.join(missing)} under {reference_root(cfg)}; run "
                f"python -m lifelong.reference --preset {cfg.preset} --seed {cfg.seed} "
                + (f"--tasks {','.join(task_names)}" if cfg.tasks else f"--benchmark {cfg.benchmark}"))
        return None, note
    return values, ""


def train_reference(cfg: LifelongConfig, task_names: Sequence[str], task: int, *, run: RunFolder) -> float:
    """Train from scratch on ``task`` alone (no strategy), evaluate it, cache and return its success rate."""
    from envs.metaworld import BucketPart, evaluate
    from lifelong.fit import demonstrations, fit_stream

    stream = Stream(
        task_names=tuple(task_names),
        buckets=(StreamBucket(index=0, parts=(BucketPart(task=task, start=0.0, stop=1.0),),
                              epochs=cfg.train.epochs_per_bucket),),
        hard_boundaries=True, name=f"reference-{task_names[task]}",
    )
    demos = demonstrations(cfg, [task_names[task]])
    demos = {task: demos[0]}
    trainer, learner = fit_stream(cfg, run=run, stream=stream, strategies=[], demos=demos,
                                  ckpt_path=run.last_checkpoint())
    success = evaluate(learner.act, tasks=[task_names[task]], task_ids=[task], episodes=cfg.eval.episodes,
                       max_steps=cfg.eval.max_steps, seed=derive_seed(cfg.seed, "reference", task),
                       workers=cfg.eval.workers)
    rate = float(np.nanmean(success))
    write_json_atomic(reference_path(cfg, task_names[task], len(task_names)),
                      {"task": task_names[task], "success": rate, "preset": cfg.preset, "seed": cfg.seed,
                       "episodes": cfg.eval.episodes, "run": str(run.path)})
    return rate


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m lifelong.reference",
                                description="Single-task reference runs for forward transfer (cached).")
    p.add_argument("--benchmark", default=None, help="cw10, cw20, bb10 (default cw10)")
    p.add_argument("--tasks", default=None, help="comma-separated Meta-World tasks (custom stream)")
    p.add_argument("--preset", default=None, help=f"size preset: {', '.join(PRESET_NAMES)}")
    p.add_argument("--seed", default=None, help="run seed (one)")
    p.add_argument("--run-root", default="runs/reference", help="where the reference runs' folders go")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args(argv)
    from configs import quiet_library_notices
    from lifelong.fit import _config_from_args, benchmark_of

    quiet_library_notices()

    try:
        ns = argparse.Namespace(strategy="finetune", benchmark=args.benchmark, tasks=args.tasks,
                                preset=args.preset, accelerator=None, devices=None, num_nodes=None, set=args.set)
        seed = int(args.seed) if args.seed else None
        cfg = _config_from_args(ns, seed)
        names = list(benchmark_of(cfg).tasks)
        for k, name in enumerate(names):
            path = reference_path(cfg, name, len(names))
            if path.is_file():
                print(f"[lifelong.reference] {name}: cached at {path}", flush=True)
                continue
            folder = Path(args.run_root) / reference_key(cfg, name, len(names))
            if (folder / RunFolder.CONFIG).is_file():
                run = RunFolder.open(folder)
            else:
                run = RunFolder.create(folder, prefix="")
            run.save_config(to_dict(cfg))
            rate = train_reference(cfg, names, k, run=run)
            print(f"[lifelong.reference] {name}: success {rate:.3f} -> {path}", flush=True)
    except (UsageError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
