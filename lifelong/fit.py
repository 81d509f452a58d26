"""The front door of continual imitation learning: ``python -m lifelong.fit``.

It composes the config (base, size preset, strategy presets, command line), looks strategies up by name (imported
lazily from ``callbacks/``), builds the stream, data, learner and callbacks, and fits the whole stream in one
``Trainer.fit``. This module and :mod:`lifelong.reference` are the only places in ``lifelong/`` that import
``callbacks/``.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import torch
from tensordict import TensorDict

from callbacks.guards import NonFiniteLossError
from configs import (
    ConfigError,
    DamagedFileError,
    RunFolder,
    UsageError,
    check_choice,
    check_resume_overrides,
    compose,
    from_dict,
    make_loggers,
    quiet_library_notices,
    resume_point,
    to_dict,
)
from configs.keys import OBS
from lifelong.config import PRESET_NAMES, LifelongConfig, load_config
from lifelong.data import StreamDataModule, load_demonstrations
from lifelong.learner import Learner
from lifelong.strategy import Strategy, StreamDispatcher, check_composition
from lifelong.stream import Stream

# Strategy name -> "module:Class", imported only when named. Later issues add their strategies here.
STRATEGIES: dict[str, str] = {
    "finetune": "callbacks.finetune:FinetuneStrategy",
    "multitask": "callbacks.multitask:MultitaskStrategy",
    "tdgr": "callbacks.replay.tdgr:TDGRStrategy",
    "dgr": "callbacks.replay.tdgr:DGRStrategy",
    "cril": "callbacks.replay.cril:CRILStrategy",
    "ewc": "callbacks.ewc:EWCStrategy",
    "packnet": "callbacks.packnet:PackNetStrategy",
    "l2": "callbacks.l2:L2Strategy",
}

# Method flags of the command line -> (strategies that take it, their option name). A flag goes into
# ``strategy_options.<strategy>.<option>`` of every strategy of the composition that takes it.
STRATEGY_FLAGS: dict[str, tuple[tuple[str, ...], str]] = {
    "generator": (("tdgr", "dgr", "cril"), "generator"),
    "replay_ratio": (("tdgr", "dgr", "cril"), "replay_ratio"),
    "ewc_lambda": (("ewc",), "lam"),
}

COMMAND = "python -m lifelong.fit"
RUN_DIR_ENV = "LONGHORIZON_RUN_DIR"  # set by rank 0 so that DDP children reopen the same run folder
CKPT_ENV = "LONGHORIZON_CKPT"


def build_strategies(names: Sequence[str], options: Mapping[str, Any]) -> list[Strategy]:
    """Instantiate strategies by registry name, with their ``strategy_options`` as keyword arguments.

    Raises:
        UsageError: an unknown name (listing the accepted ones), or a conflicting or duplicated composition.
    """
    out = []
    for name in names:
        check_choice(name, STRATEGIES, what="strategy")
        module, cls = STRATEGIES[name].split(":")
        kwargs = dict(options.get(name) or {})
        try:
            out.append(getattr(importlib.import_module(module), cls)(**kwargs))
        except TypeError as err:
            raise ConfigError(f"config key 'strategy_options.{name}': {err}") from None
    try:
        check_composition(out)
    except ValueError as err:
        raise UsageError(str(err)) from None
    return out


def config_strategies(cfg: LifelongConfig) -> list[Strategy]:
    """:func:`build_strategies` for a whole config, checked against its data (called before a run folder is made).

    Raises:
        ConfigError: a generator built for fewer steps than the demonstrations have (``max_timestep`` below
            ``data.max_steps``), besides everything :func:`build_strategies` refuses.
        UsageError: a ``generator_checkpoint`` that is missing, unreadable, or made for another run shape.
    """
    strategies = build_strategies(cfg.strategies, cfg.strategy_options)
    stream = None
    for s in strategies:
        if getattr(s, "generator_checkpoint", None):  # the file and every identity key but obs_dim (needs data)
            stream = stream or build_stream(cfg, strategies)
            s.check_generator_checkpoint(s.identity_for(stream))
        limit = getattr(s, "max_timestep", None)
        if limit is not None and cfg.data.max_steps > limit:
            raise ConfigError(f"data.max_steps={cfg.data.max_steps} exceeds strategy_options.{s.name}.max_timestep="
                              f"{limit}, the longest trajectory its generator is built for; raise it with --set "
                              f"strategy_options.{s.name}.max_timestep={cfg.data.max_steps}")
    return strategies


def benchmark_of(cfg: LifelongConfig):
    """The ``envs.metaworld.Benchmark`` a config names (``tasks`` makes it a custom stream)."""
    from envs.metaworld import get_benchmark

    if cfg.tasks:
        return get_benchmark("custom", list(cfg.tasks))
    return get_benchmark(cfg.benchmark)


def build_stream(cfg: LifelongConfig, strategies: Sequence[Strategy]) -> Stream:
    """The benchmark's stream, reshaped by each strategy in order."""
    stream = Stream.from_benchmark(benchmark_of(cfg), epochs_per_bucket=cfg.train.epochs_per_bucket)
    for s in strategies:
        stream = s.adapt_stream(stream)
    return stream


def show_progress(cfg: LifelongConfig) -> bool:
    """Progress bars on: ``trainer.progress_bar``, or by default when stderr is a terminal."""
    return sys.stderr.isatty() if cfg.trainer.progress_bar is None else bool(cfg.trainer.progress_bar)


def demonstrations(cfg: LifelongConfig, task_names: Sequence[str], *, progress: bool = True) -> dict[int, TensorDict]:
    d = cfg.data
    return load_demonstrations(
        task_names, demos_per_task=d.demos_per_task, max_steps=d.max_steps, seed=d.seed, workers=d.workers,
        cache_dir=d.cache_dir, progress=progress,
    )


def make_learner(cfg: LifelongConfig, num_tasks: int) -> Learner:
    t = cfg.train
    pl.seed_everything(cfg.seed, workers=False, verbose=False)
    return Learner(
        num_tasks=num_tasks, hidden=t.hidden, layers=t.layers, lr=t.lr, betas=tuple(t.betas), eps=t.eps,
        weight_decay=t.weight_decay, observation_norm=t.observation_norm, clip_actions=t.clip_actions,
        log_every_n_steps=t.log_every_n_steps,
    )


def ddp_strategy(cfg: LifelongConfig) -> str:
    s = cfg.trainer.strategy
    if s == "auto" and cfg.trainer.devices * cfg.trainer.num_nodes > 1:
        return "ddp"  # subprocess launch re-runs the front door (`python -m lifelong.fit`); gloo on the CPU
    return s


def fit_stream(
    cfg: LifelongConfig,
    *,
    run: RunFolder,
    stream: Stream,
    strategies: Sequence[Strategy],
    callbacks: Sequence[pl.Callback] = (),
    demos: Mapping[int, TensorDict] | None = None,
    ckpt_path: str | Path | None = None,
) -> tuple[pl.Trainer, Learner]:
    """Fit the learner on the whole stream, with checkpoints, loggers and resume.

    Args:
        cfg: the resolved config.
        run: the run folder.
        stream: the (adapted) stream.
        strategies: strategy callbacks (already composed and checked).
        callbacks: other stream callbacks (evaluation).
        demos: demonstrations per task id (loaded if None).
        ckpt_path: resume point (``last.ckpt``) or None.

    Returns:
        The trainer and the trained learner.
    """
    from callbacks.checkpoint import (
        AtomicCheckpointIO,
        SavedConfig,
        last_checkpoint_callback,
    )
    from callbacks.guards import EpochSeed, NaNGuard
    from callbacks.optimizer import ResetOptimizer

    check_composition(strategies)
    # Adam's second moments of weights that stop getting gradient (dead ReLUs, unused one-hot columns) decay into
    # denormal floats, which made each CPU optimizer step 10-15x slower after a few thousand steps (measured).
    torch.set_flush_denormal(True)
    if cfg.trainer.threads:
        torch.set_num_threads(cfg.trainer.threads)
    if demos is None:
        demos = demonstrations(cfg, stream.task_names, progress=show_progress(cfg))
    learner = make_learner(cfg, stream.num_tasks)
    dispatcher = StreamDispatcher(
        stream, seed=cfg.seed, checkpoint_dir=run.checkpoints, artifact_root=run.path / "strategy_state"
    )
    datamodule = StreamDataModule(
        stream=stream, demos=demos, demos_per_task=cfg.data.demos_per_task, batch_size=cfg.train.batch_size,
        seed=cfg.seed, events=dispatcher,
    )
    if ckpt_path is None:
        learner.fit_normaliser(datamodule.bucket_data(0)[OBS])
    trainer = pl.Trainer(
        max_epochs=stream.total_epochs,
        reload_dataloaders_every_n_epochs=1,
        accelerator=cfg.trainer.accelerator,
        devices=cfg.trainer.devices,
        num_nodes=cfg.trainer.num_nodes,
        precision=cfg.trainer.precision,
        strategy=ddp_strategy(cfg),
        logger=make_loggers(run, cfg.trainer.loggers),
        callbacks=[
            EpochSeed(cfg.seed),
            NaNGuard(describe=dispatcher.describe),
            dispatcher,
            *([ResetOptimizer()] if cfg.train.reset_optimizer else []),
            *strategies,
            *callbacks,
            SavedConfig(run.load_config() if run.config_path.is_file() else to_dict(cfg)),
            last_checkpoint_callback(run.checkpoints),
        ],
        plugins=[AtomicCheckpointIO()],
        enable_progress_bar=show_progress(cfg),
        enable_model_summary=False,
        log_every_n_steps=cfg.train.log_every_n_steps,
        num_sanity_val_steps=0,
        limit_val_batches=0,
        default_root_dir=str(run.path),
        use_distributed_sampler=False,  # EpochBatches shards by rank itself
    )
    os.environ[RUN_DIR_ENV] = str(run.path)  # DDP children (re-running this command) reopen this folder
    os.environ[CKPT_ENV] = str(ckpt_path or "")
    trainer.fit(learner, datamodule=datamodule, ckpt_path=str(ckpt_path) if ckpt_path else None)
    return trainer, learner


# -- one run -------------------------------------------------------------------------------------------------------
def run_one(cfg: LifelongConfig, run: RunFolder, *, ckpt_path: str | Path | None = None) -> dict[str, Any]:
    """Train and evaluate one seed into ``run``; returns its metrics (also in ``run/metrics.json``)."""
    from callbacks.evaluation import EvaluationCallback
    from lifelong.reference import load_reference

    strategies = config_strategies(cfg)
    stream = build_stream(cfg, strategies)
    reference, note = load_reference(cfg, stream.task_names)
    evaluation = EvaluationCallback(
        stream=stream, episodes=cfg.eval.episodes, max_steps=cfg.eval.max_steps, seed=cfg.seed,
        workers=cfg.eval.workers, run_dir=run.path, reference=reference, reference_note=note,
        before_first=cfg.eval.before_first,
        extra_metrics={"benchmark": stream.name, "strategies": list(cfg.strategies), "seed": cfg.seed,
                       "preset": cfg.preset},
    )
    trainer, _ = fit_stream(cfg, run=run, stream=stream, strategies=strategies, callbacks=[evaluation],
                            ckpt_path=ckpt_path)
    if not trainer.is_global_zero:
        return {}
    if not (evaluation.matrix[1:] == evaluation.matrix[1:]).all():
        raise RuntimeError(f"run {run.path} ended with an incomplete success matrix")
    evaluation.write_metrics(trainer)  # idempotent: a resume of a finished run rewrites the same file
    return evaluation.metrics()


def _print_summary(metrics: Mapping[str, Any], run: RunFolder) -> None:
    keys = ("average_success", "forgetting", "forward_transfer", "forward_transfer_fixed_ref_0.5")
    parts = [f"{k} {metrics[k]:.3f}" for k in keys if isinstance(metrics.get(k), (int, float))]
    print(f"[lifelong.fit] {run.path}: " + ", ".join(parts), flush=True)


# -- the command ---------------------------------------------------------------------------------------------------
EPILOG = """examples:
  python -m lifelong.fit --strategy tdgr --benchmark cw10 --preset small
  python -m lifelong.fit --strategy dgr --benchmark bb10 --preset smoke --generator gan --replay-ratio 0.7
  python -m lifelong.fit --strategy tdgr --replay-ratio 0.5,0.7,0.9 --seed 1,2 --run-dir runs/ratio  # ablation
  python -m lifelong.fit --strategy multitask --benchmark cw10 --preset small --seed 1,2,3
  python -m lifelong.fit --strategy finetune --tasks hammer,push-wall --preset smoke --run-dir runs/try
  python -m lifelong.fit --resume runs/try                      # continue a killed run
  python -m lifelong.fit --resume runs/try --from-previous      # ... from an earlier point when a file is damaged
  python -m lifelong.fit --preset smoke --tasks hammer,push --devices 2 --accelerator cpu   # DDP (gloo)
  python -m lifelong.fit --preset small --set train.lr=3e-4 --set eval.episodes=50

presets change sizes only: smoke (a minute), small (CPU; CW10: Finetune 13 min, t-DGR 1 h 55 min on one core),
paper (the thesis, for a GPU).
forward transfer needs the single-task reference: python -m lifelong.reference --benchmark cw10 --preset small
"""


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m lifelong.fit", description="Continual imitation learning on a Meta-World stream of buckets.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--strategy", default=None, help=f"strategy or comma-separated composition "
                                                    f"(accepted: {', '.join(STRATEGIES)}); default finetune")
    p.add_argument("--benchmark", default=None, help="cw10, cw20, bb10 (default cw10); ignored with --tasks")
    p.add_argument("--tasks", default=None, help="comma-separated Meta-World tasks: a custom hard-boundary stream")
    p.add_argument("--preset", default=None, help=f"size preset: {', '.join(PRESET_NAMES)} (default small)")
    p.add_argument("--seed", default=None, help="run seed, or comma-separated seeds run one after another")
    p.add_argument("--run-dir", default=None, help="run folder (default runs/<strategy>-<benchmark>-<time>)")
    p.add_argument("--resume", default=None, metavar="RUN_DIR",
                   help="continue the run in RUN_DIR from last.ckpt with its saved config (--accelerator, --devices, "
                        "--num-nodes and --set of trainer.threads, trainer.progress_bar, eval.workers, data.workers "
                        "may change)")
    p.add_argument("--from-previous", action="store_true",
                   help="with --resume: when a file of the run folder is damaged (cut short by a full disk or a "
                        "stopped copy), move it to RUN_DIR/set-aside/ and continue from the newest earlier point that "
                        "does without it (last.prev.ckpt, else the latest bucket-XX.ckpt), restoring config.yaml "
                        "from the checkpoint; without it such a run is refused, naming the file")
    p.add_argument("--accelerator", default=None, help="Lightning accelerator (auto, cpu, gpu)")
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
    return p.parse_args(argv)


def _config_from_args(args: argparse.Namespace, seed: int | None) -> LifelongConfig:
    from envs.metaworld import BENCHMARK_NAMES, UnknownNameError, canonical_task

    strategies = [s.strip() for s in (args.strategy or "finetune").split(",") if s.strip()]
    if not strategies:
        raise UsageError(f"--strategy names no strategy in {args.strategy!r}; choose from {', '.join(STRATEGIES)} "
                         "(a comma list composes them)")
    for s in strategies:
        check_choice(s, STRATEGIES, what="strategy")
    layer: dict[str, Any] = {}
    if args.tasks:
        try:
            layer["tasks"] = [canonical_task(t) for t in args.tasks.split(",") if t.strip()]
        except UnknownNameError as err:
            raise UsageError(str(err)) from None
        layer["benchmark"] = "custom"
    elif args.benchmark:
        check_choice(args.benchmark.lower(), [b for b in BENCHMARK_NAMES if b != "custom"], what="benchmark")
        layer["benchmark"] = args.benchmark.lower()
    if seed is not None:
        layer["seed"] = seed
    options: dict[str, dict[str, Any]] = {}
    for flag, (takers, option) in STRATEGY_FLAGS.items():
        value = getattr(args, flag, None)  # callers with a narrower CLI (lifelong.reference) have no such flag
        if value is None:
            continue
        named = [s for s in strategies if s in takers]
        if not named:
            raise UsageError(f"--{flag.replace('_', '-')} applies to the strategies {', '.join(takers)}; "
                             f"the composition is {','.join(strategies)}")
        for s in named:
            options.setdefault(s, {})[option] = value
    if options:
        layer["strategy_options"] = options
    trainer = {k: v for k, v in (("accelerator", args.accelerator), ("devices", args.devices),
                                 ("num_nodes", args.num_nodes)) if v is not None}
    if trainer:
        layer["trainer"] = trainer
    return load_config(preset=args.preset or "small", strategies=strategies, layers=[layer], overrides=args.set)


def _seeds(text: str | None) -> list[int | None]:
    return _distinct_list(text, int, "--seed", "an integer or comma-separated integers")


def _ratios(text: str | None) -> list[float | None]:
    return _distinct_list(text, float, "--replay-ratio", "a number in [0, 1) or comma-separated numbers")


def _distinct_list(text: str | None, parse, flag: str, accepted: str) -> list:
    """``flag``'s comma list parsed item by item (``[None]`` when the flag is absent); refused when an item does not
    parse, when it names nothing, or when it repeats a value (two runs would share a folder)."""
    if text is None:
        return [None]
    try:
        values = [parse(v) for v in str(text).split(",") if v.strip()]
    except ValueError:
        raise UsageError(f"{flag} must be {accepted}, got {text!r}") from None
    if not values:
        raise UsageError(f"{flag} must be {accepted}, got {text!r}")
    repeated = sorted({v for v in values if values.count(v) > 1})
    if repeated:
        raise UsageError(f"{flag} names {repeated[0]:g} twice in {text!r}; give each value once")
    return values


def _sweep(args: argparse.Namespace) -> list[tuple[str, LifelongConfig]]:
    """``(subfolder name, config)`` for every replay ratio x seed asked for, in that order ("" for a single run)."""
    seeds, ratios = _seeds(args.seed), _ratios(args.replay_ratio)
    out = []
    for r in ratios:
        for s in seeds:
            parts = ([f"r{r:g}"] if len(ratios) > 1 else []) + ([f"seed-{s}"] if len(seeds) > 1 else [])
            out.append(("-".join(parts), _config_from_args(argparse.Namespace(**{**vars(args), "replay_ratio": r}), s)))
    return out


def replay_ratio_of(cfg: LifelongConfig) -> float | None:
    """The replay ratio of a config's generative-replay strategy (None when it has none)."""
    for s in cfg.strategies:
        if s in STRATEGY_FLAGS["replay_ratio"][0]:
            value = (cfg.strategy_options.get(s) or {}).get("replay_ratio")
            return None if value is None else float(value)
    return None


def _natural_key(path: Path) -> list[Any]:
    """Sort key that orders seed-2 before seed-10."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name)]


# Keys a resumed run may change with --set: where and how fast it runs, never what it computes.
RESUME_KEYS = frozenset({"trainer.threads", "trainer.progress_bar", "eval.workers", "data.workers"})


def describe_resume_point(ckpt: Mapping[str, Any]) -> str:
    """Where a checkpoint stands in the stream: ``after epoch 3, step 42: bucket 1/2 done``."""
    from configs.resume import describe_checkpoint

    d = (ckpt.get("callbacks") or {}).get(StreamDispatcher.__qualname__) or {}
    if not d:
        return describe_checkpoint(ckpt)
    n, started, ended = d.get("num_buckets"), int(d.get("started", -1)), int(d.get("ended", -1))
    where = f"bucket {ended + 1}/{n} done" if started == ended else f"in bucket {started + 1}/{n}"
    return f"{describe_checkpoint(ckpt)}: {where}"


def resume_hooks(run: RunFolder) -> dict[str, Any]:
    """How ``--resume`` checks a lifelong run folder (:func:`configs.resume.plan_resume`): the bucket checkpoints
    are earlier resume points, a checkpoint needs the strategy files its strategies' state names (until the stream
    is trained to its end), and everything else under ``strategy_state/`` is checked too."""
    from configs.integrity import artifact_units

    state_root = run.path / "strategy_state"
    built: list[tuple[Mapping[str, Any], list[Strategy]]] = []

    def strategies(config: Mapping[str, Any]) -> list[Strategy]:
        if not built or built[0][0] is not config:
            cfg = compose(LifelongConfig, [dict(config)])
            built[:] = [(config, build_strategies(cfg.strategies, cfg.strategy_options))]
        return built[0][1]

    def needs(config: Mapping[str, Any], ckpt: Mapping[str, Any], newest: Mapping[str, Any]) -> list[Path]:
        states = ckpt.get("callbacks") or {}
        d = states.get(StreamDispatcher.__qualname__) or {}
        if d and int(d.get("ended", -1)) >= int(d.get("num_buckets", 0)) - 1:
            return []  # trained to the end: a resume only writes the metrics again
        return [s.artifact_folder(state_root) / f for s in strategies(config)
                for f in s.resume_files(states.get(s.state_key) or {})]

    return {"earlier": sorted(run.checkpoints.glob("bucket-*.ckpt"), key=_natural_key, reverse=True),
            "needs": needs, "scan": lambda config: artifact_units(state_root), "describe": describe_resume_point}


def _resume(path: str, overrides: Sequence[str] = (), *, from_previous: bool = False
            ) -> list[tuple[LifelongConfig, RunFolder, Path | None]]:
    check_resume_overrides(overrides, RESUME_KEYS)
    root = Path(path)
    if not (root / RunFolder.CONFIG).is_file() and root.is_dir():
        subs = sorted((p for p in root.iterdir() if (p / RunFolder.CONFIG).is_file()), key=_natural_key)
        if subs:  # a multi-seed (or replay-ratio sweep) parent folder: resume every run in it
            return [job for s in subs for job in _resume(str(s), overrides, from_previous=from_previous)]
    run = RunFolder.open(path)
    saved, ckpt = resume_point(run, from_previous=from_previous, command=COMMAND, **resume_hooks(run))
    return [(compose(LifelongConfig, [saved], overrides=list(overrides)), run, ckpt)]


def _explained(err: DamagedFileError, run: RunFolder | None) -> DamagedFileError:
    """A damaged file found during the run, with what ``--resume`` would do about it (the resume check's message)."""
    if err.advice or run is None:
        return err
    from configs.resume import plan_resume

    plan = plan_resume(run, **resume_hooks(run))
    return plan.refusal(COMMAND) if plan.damaged else err


def _aggregate(parent: Path, results: list[tuple[LifelongConfig, dict[str, Any]]]) -> None:
    """Mean and 90% interval over the seeds of each replay ratio: ``aggregate.json``, or one
    ``aggregate-r<R>.json`` per ratio for a sweep."""
    from configs import write_json_atomic
    from lifelong.metrics import aggregate_seeds

    groups: dict[float | None, list[dict[str, Any]]] = {}
    for cfg, metrics in results:
        groups.setdefault(replay_ratio_of(cfg), []).append(metrics)
    descriptive = {"seed", "episodes_per_task", "num_buckets", "num_tasks"}
    for ratio, group in groups.items():
        if len(group) < 2:
            continue
        name = "aggregate.json" if len(groups) == 1 else f"aggregate-r{ratio:g}.json"
        agg = aggregate_seeds([{k: v for k, v in r.items() if k not in descriptive} for r in group])
        write_json_atomic(parent / name, {"seeds": [r.get("seed") for r in group], "replay_ratio": ratio,
                                          "metrics": agg})
        print(f"[lifelong.fit] {parent / name}: " + ", ".join(
            f"{k} {v['mean']:.3f} +- {v['ci90']:.3f}" for k, v in agg.items()
            if k in ("average_success", "forgetting", "forward_transfer")), flush=True)
    if len(groups) > 1:
        print("[lifelong.fit] replay ratio -> average success: " + ", ".join(
            f"{r:g}: {sum(m['average_success'] for m in g) / len(g):.3f}" for r, g in groups.items()), flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    quiet_library_notices()
    args = parse_args(argv)
    current: RunFolder | None = None
    try:
        if args.from_previous and not args.resume:
            raise UsageError("--from-previous goes with --resume RUN_DIR (it picks an earlier resume point)")
        child_dir = os.environ.get(RUN_DIR_ENV) if os.environ.get("LOCAL_RANK", "0") != "0" else None
        if child_dir:  # a DDP child launched by Lightning: same folder, same config, same resume point
            run = RunFolder.open(child_dir)
            cfg = from_dict(LifelongConfig, run.load_config())
            run_one(cfg, run, ckpt_path=os.environ.get(CKPT_ENV) or None)
            return 0
        if args.resume:
            ignored = [f for f, v in (("--strategy", args.strategy), ("--benchmark", args.benchmark),
                                      ("--tasks", args.tasks), ("--preset", args.preset), ("--seed", args.seed),
                                      ("--run-dir", args.run_dir), ("--generator", args.generator),
                                      ("--replay-ratio", args.replay_ratio), ("--ewc-lambda", args.ewc_lambda))
                       if v is not None and v != []]
            if ignored:
                raise UsageError(f"--resume continues the run with its saved config.yaml; drop {', '.join(ignored)}")
            jobs = _resume(args.resume, args.set, from_previous=args.from_previous)
            for cfg, _, _ in jobs:  # hardware may change across a resume; the method may not
                for key, value in (("accelerator", args.accelerator), ("devices", args.devices),
                                   ("num_nodes", args.num_nodes)):
                    if value is not None:
                        setattr(cfg.trainer, key, value)
            parent = Path(args.resume) if len(jobs) > 1 else None
        else:
            sweep = _sweep(args)
            cfgs = [c for _, c in sweep]
            for c in cfgs:  # a bad strategy option is refused before any run folder exists
                config_strategies(c)
            if len(cfgs) > 1 and cfgs[0].trainer.devices * cfgs[0].trainer.num_nodes > 1:
                raise UsageError("several --seed or --replay-ratio values with DDP: launch one command per run "
                                 "instead")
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
        results = []
        for cfg, run, ckpt in jobs:
            current = run
            metrics = run_one(cfg, run, ckpt_path=ckpt)
            if metrics:
                _print_summary(metrics, run)
                results.append((cfg, metrics))
        if parent is not None and len(results) > 1:
            _aggregate(parent, results)
    except DamagedFileError as err:
        print(f"error: {_explained(err, current)}", file=sys.stderr)
        return 2
    except UsageError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except NonFiniteLossError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
