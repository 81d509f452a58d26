"""The front door of continual imitation learning: ``python -m lifelong.fit``.

An argparse shell over :mod:`lifelong.run`: it parses the flags, makes one run folder per seed (and replay ratio),
and hands each run to :func:`lifelong.run.run_one`; ``--resume`` continues them (:func:`lifelong.run.resume_jobs`).
Errors and exit codes follow the run kernel (:func:`configs.kernel.run_command`).
"""

from __future__ import annotations

import argparse
import os
import shlex
from collections.abc import Sequence
from pathlib import Path

from configs import DamagedFileError, RunFolder, UsageError, comma_items, from_dict, to_dict
from configs.cli import CommandParser
from configs.kernel import ACCELERATORS, RESUME_KEYS, run_command
from lifelong.config import PRESET_NAMES, LifelongConfig
from lifelong.registry import strategy_registry
from lifelong.run import (
    CKPT_ENV,
    RUN_DIR_ENV,
    STRATEGY_FLAGS,
    aggregate_runs,
    config_from_options,
    explain_damage,
    print_summary,
    resume_jobs,
    run_one,
)

# -- the command ---------------------------------------------------------------------------------------------------
EPILOG = """examples:
  python -m lifelong.fit --strategy tdgr --benchmark cw10 --preset small
  python -m lifelong.fit --strategy dgr --benchmark bb10 --preset smoke --generator gan --replay-ratio 0.7
  python -m lifelong.fit --strategy tdgr --replay-ratio 0.5,0.7,0.9 --seed 1,2 --run-dir runs/ratio  # ablation
  python -m lifelong.fit --strategy multitask --benchmark cw10 --preset small --seed 1,2,3
  python -m lifelong.fit --strategy finetune --tasks hammer,push-wall --preset smoke --run-dir runs/try
  python -m lifelong.fit --strategy tdgr --preset small --set train.lr=3e-4 --print-config   # what would run
  python -m lifelong.fit --resume runs/try                      # continue a killed run
  python -m lifelong.fit --resume runs/try --from-previous      # ... from an earlier point when a file is damaged
  python -m lifelong.fit --preset smoke --tasks hammer,push --devices 2 --accelerator cpu   # DDP (gloo)
  python -m lifelong.fit --preset small --set train.lr=3e-4 --set eval.episodes=50

presets change sizes only: smoke (a minute or two; the first run also collects and caches the demonstrations),
small (for CPU cores; about an hour a run on one core, up to 2 h for a generative method on CW10 and 2.5 h
on CW20), paper (the thesis, for a GPU).
forward transfer needs the single-task reference: python -m lifelong.reference --benchmark cw10 --preset small

exit codes: 0 done, 1 the run stopped on a non-finite loss, 2 bad usage (unknown name, malformed config: the
message names the key; a damaged run-folder file: the message names it and what to do), 130 interrupted
"""


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = CommandParser(
        prog="python -m lifelong.fit", description="Continual imitation learning on a Meta-World stream of buckets.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--strategy", default=None, help=f"strategy or comma-separated composition "
                                                    f"(accepted: {', '.join(strategy_registry())}; a package adds "
                                                    "its own under the entry-point group longhorizon.strategies); "
                                                    "default finetune")
    p.add_argument("--benchmark", default=None, help="cw10, cw20, bb10 (default cw10); not with --tasks")
    p.add_argument("--tasks", default=None, help="comma-separated Meta-World tasks: a custom hard-boundary stream (a "
                                                 "task named again is revisited, as CW20 repeats CW10)")
    p.add_argument("--preset", default=None, help=f"size preset: {', '.join(PRESET_NAMES)} (default small)")
    p.add_argument("--seed", default=None, help="run seed, or comma-separated seeds run one after another")
    p.add_argument("--run-dir", default=None, help="run folder (default runs/<strategy>-<benchmark>-<time>)")
    p.add_argument("--resume", default=None, metavar="RUN_DIR",
                   help="continue the run in RUN_DIR from last.ckpt with its saved config (--accelerator, --devices, "
                        f"--num-nodes and --set of {', '.join(sorted(RESUME_KEYS))} may change)")
    p.add_argument("--from-previous", action="store_true",
                   help="with --resume: when a file of the run folder is damaged (cut short by a full disk or a "
                        "stopped copy), move it to RUN_DIR/set-aside/ and continue from the newest earlier point that "
                        "does without it (last.prev.ckpt, else the latest bucket-XX.ckpt), restoring config.yaml "
                        "from the checkpoint; without it such a run is refused, naming the file")
    p.add_argument("--accelerator", default=None,
                   help=f"Lightning accelerator: {' | '.join(ACCELERATORS)} (default auto)")
    p.add_argument("--devices", type=int, default=None, help="devices per node (DDP when devices x nodes > 1)")
    p.add_argument("--num-nodes", type=int, default=None, help="nodes (DDP)")
    p.add_argument("--generator", default=None, type=str.lower,
                   help="generator backbone of tdgr/dgr/cril: diffusion | gan")
    p.add_argument("--replay-ratio", default=None, metavar="R",
                   help="tdgr/dgr/cril: fraction of every batch that is replay (thesis 0.9), or comma-separated "
                        "ratios run one after another (the thesis' ablation: 0.5,0.6,0.7,0.8,0.9)")
    p.add_argument("--ewc-lambda", type=float, default=None, metavar="LAMBDA",
                   help="ewc: the Fisher penalty multiplier (thesis 1e2)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="config override, e.g. train.lr=1e-3 (repeatable)")
    p.add_argument("--print-config", action="store_true",
                   help="print the resolved config of the run (of each run, for several --seed or --replay-ratio "
                        "values), as its config.yaml will hold it, after every check a run makes before it starts; "
                        "then exit without running")
    return p.parse_args(argv)


def _seeds(text: str | None) -> list[int | None]:
    return _distinct_list(text, int, "--seed", "an integer or comma-separated integers", example="1,2,3")


def _ratios(text: str | None) -> list[float | None]:
    return _distinct_list(text, float, "--replay-ratio", "a number in [0, 1) or comma-separated numbers",
                          example="0.5,0.7,0.9")


def _distinct_list(text: str | None, parse, flag: str, accepted: str, *, example: str) -> list:
    """``flag``'s comma list parsed item by item (``[None]`` when the flag is absent); refused when an item does not
    parse, when it names nothing, or when it repeats a value (two runs would share a folder)."""
    if text is None:
        return [None]
    items = comma_items(text, flag=flag, example=example)
    try:
        values = [parse(v) for v in items]
    except ValueError:
        raise UsageError(f"{flag} must be {accepted}, got {text!r}") from None
    repeated = sorted({v for v in values if values.count(v) > 1})
    if repeated:
        raise UsageError(f"{flag} names {repeated[0]:g} twice in {text!r}; give each value once")
    return values


def options_config(args: argparse.Namespace, *, seed: int | None, replay_ratio: float | None) -> LifelongConfig:
    """The config of one run of the command line ``args`` (one seed, one replay ratio)."""
    flags = {f: getattr(args, f) for f in STRATEGY_FLAGS}
    flags["replay_ratio"] = replay_ratio
    return config_from_options(strategy=args.strategy, benchmark=args.benchmark, tasks=args.tasks, preset=args.preset,
                               seed=seed, overrides=args.set, accelerator=args.accelerator, devices=args.devices,
                               num_nodes=args.num_nodes, **flags)


def _sweep(args: argparse.Namespace) -> list[tuple[str, LifelongConfig]]:
    """``(subfolder name, config)`` for every replay ratio x seed asked for, in that order ("" for a single run)."""
    seeds, ratios = _seeds(args.seed), _ratios(args.replay_ratio)
    out = []
    for r in ratios:
        for s in seeds:
            parts = ([f"r{r:g}"] if len(ratios) > 1 else []) + ([f"seed-{s}"] if len(seeds) > 1 else [])
            out.append(("-".join(parts), options_config(args, seed=s, replay_ratio=r)))
    return out


def check_arguments(argv: Sequence[str]) -> list[dict]:
    """Refuse a new run's command line as ``python -m lifelong.fit`` would, without running it (the experiments
    harness checks a table's runs with it before any starts).

    Returns:
        the config of each run it would start, as its ``config.yaml`` would hold it.

    Raises:
        UsageError: what the command would refuse, in its words.
    """
    try:
        args = parse_args(argv)
    except SystemExit:
        raise UsageError(f"lifelong.fit does not take {' '.join(argv)!r} (see python -m lifelong.fit --help)") from None
    # each run's config, composed with every check a run makes (its strategies built and checked)
    return [to_dict(cfg) for _, cfg in _sweep(args)]


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    current: list[RunFolder] = []  # the run going on, for what a damaged file found during it means
    resumable: list[str] = []  # what --resume continues once the run folders exist (a sweep's parent folder)

    def body() -> int:
        if args.from_previous and not args.resume:
            raise UsageError("--from-previous goes with --resume RUN_DIR (it picks an earlier resume point)")
        child_dir = os.environ.get(RUN_DIR_ENV) if os.environ.get("LOCAL_RANK", "0") != "0" else None
        if child_dir:  # a DDP child launched by Lightning: same folder, same config, same resume point
            run = RunFolder.open(child_dir)
            cfg = from_dict(LifelongConfig, run.load_config())
            run_one(cfg, run, ckpt_path=os.environ.get(CKPT_ENV) or None)
            return 0
        if args.resume and args.print_config:
            raise UsageError("--print-config shows a new run's config; a run folder's is its config.yaml")
        if args.resume:
            ignored = [f for f, v in (("--strategy", args.strategy), ("--benchmark", args.benchmark),
                                      ("--tasks", args.tasks), ("--preset", args.preset), ("--seed", args.seed),
                                      ("--run-dir", args.run_dir), ("--generator", args.generator),
                                      ("--replay-ratio", args.replay_ratio), ("--ewc-lambda", args.ewc_lambda))
                       if v is not None and v != []]
            if ignored:
                raise UsageError(f"--resume continues the run with its saved config.yaml; drop {', '.join(ignored)}")
            jobs = resume_jobs(args.resume, args.set, from_previous=args.from_previous)
            for cfg, _, _ in jobs:  # hardware may change across a resume; the method may not
                for key, value in (("accelerator", args.accelerator), ("devices", args.devices),
                                   ("num_nodes", args.num_nodes)):
                    if value is not None:
                        setattr(cfg.trainer, key, value)
            parent = Path(args.resume) if len(jobs) > 1 else None
        else:
            sweep = _sweep(args)
            cfgs = [c for _, c in sweep]
            if len(cfgs) > 1 and cfgs[0].trainer.devices * cfgs[0].trainer.num_nodes > 1:
                raise UsageError("several --seed or --replay-ratio values with DDP: launch one command per run "
                                 "instead")
            if args.print_config:
                print("---\n".join((f"# {name}\n" if name else "") + RunFolder.config_text(to_dict(c))
                                   for name, c in sweep), end="")
                return 0
            prefix = f"{'+'.join(cfgs[0].strategies)}-{cfgs[0].benchmark}-{cfgs[0].preset}"
            if len(cfgs) == 1:
                runs = [RunFolder.create(args.run_dir, prefix=prefix)]
                parent = None
            else:
                parent = RunFolder.create(args.run_dir, prefix=prefix, subfolders=False).path
                runs = [RunFolder.create(parent / name, prefix=prefix) for name, _ in sweep]
            for cfg, run in zip(cfgs, runs):
                run.save_config(to_dict(cfg))
            jobs = [(cfg, run, None) for cfg, run in zip(cfgs, runs)]
        resumable[:] = [str(parent if parent is not None else jobs[0][1].path)] if jobs else []
        results = []
        for cfg, run, ckpt in jobs:
            current[:] = [run]
            metrics = run_one(cfg, run, ckpt_path=ckpt)
            if metrics:
                print_summary(metrics, run)
                results.append((cfg, metrics))
        if parent is not None and len(results) > 1:
            aggregate_runs(parent, results)
        return 0

    def explain(err: DamagedFileError) -> str:
        return str(explain_damage(err, current[0] if current else None))

    def interrupted() -> str:
        return f"interrupted; continue with --resume {shlex.quote(resumable[0]) if resumable else 'RUN_DIR'}"

    return run_command("lifelong.fit", body, explain=explain, interrupted=interrupted)


if __name__ == "__main__":
    raise SystemExit(main())
