"""Continual imitation learning as library functions: the config of a run, its strategies, stream and learner, one
``Trainer.fit`` over the whole stream, and the single-task references forward transfer needs.

``python -m lifelong.fit`` and ``python -m lifelong.reference`` are argparse shells over these functions
(:func:`config_from_options`, :func:`run_one`, :func:`resume_jobs`, :func:`train_reference`); the Trainer, seeds and
exit codes come from the run kernel both chapters share (:mod:`configs.kernel`). This module is the only place in
``lifelong/`` that imports ``callbacks/``.

Examples:
    >>> cfg = config_from_options(strategy="tdgr", benchmark="cw10", preset="small", seed=1)  # doctest: +SKIP
    >>> run = RunFolder.create("runs/tdgr-cw10", prefix="tdgr"); run.save_config(to_dict(cfg))  # doctest: +SKIP
    >>> metrics = run_one(cfg, run)  # doctest: +SKIP
"""

from __future__ import annotations

import hashlib
import importlib
import inspect
import json
import os
import re
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tensordict import TensorDict

from configs import (
    ConfigError,
    DamagedFileError,
    OptionError,
    RunFolder,
    UsageError,
    check_choice,
    check_owned_overrides,
    check_resume_overrides,
    comma_items,
    compose,
    resume_point,
    to_dict,
    write_json_atomic,
)
from configs.kernel import RESUME_KEYS, derive_seed, make_trainer, prepare_process, warn_emulated_bf16
from configs.keys import OBS
from envs import cache_root
from lifelong.config import LifelongConfig, load_config
from lifelong.data import StreamDataModule, load_demonstrations
from lifelong.learner import Learner
from lifelong.registry import strategy_registry
from lifelong.strategy import Strategy, StreamDispatcher, check_composition
from lifelong.stream import Stream, StreamBucket


def strategy_class(name: str, registry: Mapping[str, str] | None = None) -> type[Strategy]:
    """The class a strategy name stands for.

    Raises:
        UsageError: an unknown name (listing the accepted ones), or a registered one that cannot be imported or is
            not a :class:`lifelong.strategy.Strategy` (naming its "module:Class").
    """
    registry = strategy_registry() if registry is None else registry
    check_choice(name, registry, what="strategy")
    target = registry[name]
    module, _, cls = target.partition(":")
    try:
        klass = getattr(importlib.import_module(module), cls)
    except (ImportError, AttributeError, ValueError) as err:
        raise UsageError(f"strategy {name!r}: cannot import {target!r} ({err})") from None
    if not (isinstance(klass, type) and issubclass(klass, Strategy)):
        raise UsageError(f"strategy {name!r}: {target!r} is not a subclass of lifelong.strategy.Strategy")
    if klass.name != name:
        raise UsageError(f"strategy {name!r}: {target!r} names itself {klass.name!r} (its class attribute name "
                         "must be the name it is registered under)")
    return klass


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


def option_names(klass: type) -> list[str]:
    """The keyword arguments a strategy class takes, its own and those its ``**kwargs`` pass to its bases."""
    names: list[str] = []
    for base in klass.__mro__:
        if "__init__" not in vars(base) or base is object:
            continue
        params = list(inspect.signature(base.__init__).parameters.values())[1:]
        names += [p.name for p in params if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD) and p.name not in names]
        if not any(p.kind is p.VAR_KEYWORD for p in params):
            break
    return sorted(names)


def build_strategies(names: Sequence[str], options: Mapping[str, Any]) -> list[Strategy]:
    """Instantiate strategies by registry name, with their ``strategy_options`` as keyword arguments.

    Raises:
        UsageError: an unknown name (listing the accepted ones), or a conflicting or duplicated composition.
    """
    out = []
    registry = strategy_registry()
    for name in names:
        klass = strategy_class(name, registry)
        kwargs = dict(options.get(name) or {})
        accepted = option_names(klass)
        unknown = sorted(set(kwargs) - set(accepted))
        if unknown:
            raise ConfigError(f"config key 'strategy_options.{name}.{unknown[0]}': {name} has no such option; "
                              f"accepted: {', '.join(accepted) or 'none'}")
        try:
            out.append(klass(**kwargs))
        except OptionError as err:  # a strategy's own check of an option's value, naming the option
            raise ConfigError(f"config key 'strategy_options.{name}.{err.option}': "
                              f"{str(err).removeprefix(f'{name}: ')}") from None
        except UsageError:
            raise
        except (TypeError, ValueError) as err:  # a value of the wrong type for a strategy's option
            raise ConfigError(f"config key 'strategy_options.{name}': {err}") from None
    try:
        check_composition(out)
    except ValueError as err:
        raise UsageError(str(err)) from None
    return out


def config_strategies(cfg: LifelongConfig) -> tuple[list[Strategy], Stream]:
    """:func:`build_strategies` for a whole config, checked against its data (called before a run folder is made),
    and the stream they adapted (:func:`build_stream`).

    Each strategy checks the run itself (:meth:`lifelong.strategy.Strategy.check_run`: t-DGR, DGR and CRIL refuse
    demonstrations longer than their generator's ``max_timestep`` and an unusable ``generator_checkpoint``).

    Raises:
        UsageError: what a strategy refuses, besides everything :func:`build_strategies` refuses.
    """
    strategies = build_strategies(cfg.strategies, cfg.strategy_options)
    stream = build_stream(cfg, strategies)
    for s in strategies:
        s.check_run(stream, max_steps=cfg.data.max_steps)
    return strategies, stream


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
    import lightning.pytorch as pl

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
    callbacks: Sequence[Any] = (),
    demos: Mapping[int, TensorDict] | None = None,
    ckpt_path: str | Path | None = None,
) -> tuple[Any, Learner]:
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
    from callbacks.optimizer import ResetOptimizer

    check_composition(strategies)
    prepare_process(cfg.trainer.threads)
    warn_emulated_bf16(cfg.trainer.precision, cfg.trainer.accelerator)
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
    trainer = make_trainer(
        run,
        seed=cfg.seed,
        config=to_dict(cfg),
        loggers=cfg.trainer.loggers,
        describe=dispatcher.describe,
        callbacks=[dispatcher, *([ResetOptimizer()] if cfg.train.reset_optimizer else []), *strategies, *callbacks],
        progress=show_progress(cfg),
        max_epochs=stream.total_epochs,
        reload_dataloaders_every_n_epochs=1,
        accelerator=cfg.trainer.accelerator,
        devices=cfg.trainer.devices,
        num_nodes=cfg.trainer.num_nodes,
        precision=cfg.trainer.precision,
        strategy=ddp_strategy(cfg),
        log_every_n_steps=cfg.train.log_every_n_steps,
        limit_val_batches=0,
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

    strategies, stream = config_strategies(cfg)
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


def print_summary(metrics: Mapping[str, Any], run: RunFolder) -> None:
    keys = ("average_success", "forgetting", "forward_transfer", "forward_transfer_fixed_ref_0.5")
    parts = [f"{k} {metrics[k]:.3f}" for k in keys if isinstance(metrics.get(k), (int, float))]
    print(f"[lifelong.fit] {run.path}: " + ", ".join(parts), flush=True)



def config_from_options(
    *,
    strategy: str | None = None,
    benchmark: str | None = None,
    tasks: str | Sequence[str] | None = None,
    preset: str | None = None,
    seed: int | None = None,
    overrides: Sequence[str] = (),
    accelerator: str | None = None,
    devices: int | None = None,
    num_nodes: int | None = None,
    **flags: Any,
) -> LifelongConfig:
    """The resolved config of one run, from what the command line names (see ``python -m lifelong.fit --help``).

    Args:
        strategy: a strategy or a comma-separated composition (default finetune).
        benchmark: cw10, cw20 or bb10 (default cw10); not with ``tasks``.
        tasks: Meta-World tasks (a comma list or a sequence): a custom hard-boundary stream.
        preset: smoke, small (default) or paper.
        seed: the run seed (default the config's).
        overrides: ``key=value`` items (``--set``).
        accelerator, devices, num_nodes: the hardware (``trainer.*``).
        **flags: method flags of :data:`STRATEGY_FLAGS` (``generator``, ``replay_ratio``, ``ewc_lambda``), each going
            into the options of the strategies of the composition that take it.

    Raises:
        UsageError: an unknown strategy, benchmark, task or flag, or a flag no strategy of the composition takes.
        ConfigError: a malformed config or override, naming the key.
    """
    from envs.metaworld import BENCHMARK_NAMES, UnknownNameError, canonical_task

    unknown = sorted(set(flags) - set(STRATEGY_FLAGS))
    if unknown:
        raise UsageError(f"unknown method flag {unknown[0]!r}; accepted: {', '.join(STRATEGY_FLAGS)}")
    registry = strategy_registry()
    strategies = comma_items("finetune" if strategy is None else strategy, flag="--strategy", example="tdgr,ewc")
    for s in strategies:
        strategy_class(s, registry)
    check_owned_overrides(overrides, IDENTITY_KEYS)
    layer: dict[str, Any] = {}
    if tasks is not None and benchmark is not None:
        raise UsageError(f"--benchmark {benchmark} and --tasks {tasks} both name the stream; give one (--tasks makes "
                         "a custom stream)")
    if tasks is not None:
        names = comma_items(tasks, flag="--tasks", example="hammer,push-wall") if isinstance(tasks, str) else tasks
        try:
            layer["tasks"] = [canonical_task(t) for t in names]
        except UnknownNameError as err:
            raise UsageError(str(err)) from None
        if not layer["tasks"]:
            raise UsageError(f"--tasks {tasks!r} names no task; give Meta-World tasks as a comma list, e.g. "
                             "hammer,push-wall")
        layer["benchmark"] = "custom"
    elif benchmark:
        check_choice(benchmark.lower(), [b for b in BENCHMARK_NAMES if b != "custom"], what="benchmark")
        layer["benchmark"] = benchmark.lower()
    if seed is not None:
        layer["seed"] = seed
    options: dict[str, dict[str, Any]] = {}
    by_flag: dict[str, str] = {}  # config key -> the flag that set it
    for flag, (takers, option) in STRATEGY_FLAGS.items():
        value = flags.get(flag)
        if value is None:
            continue
        named = [s for s in strategies if s in takers]
        if not named:
            raise UsageError(f"--{flag.replace('_', '-')} applies to the strategies {', '.join(takers)}; "
                             f"the composition is {','.join(strategies)}")
        for s in named:
            options.setdefault(s, {})[option] = value
            by_flag[f"strategy_options.{s}.{option}"] = f"--{flag.replace('_', '-')}"
    if options:
        layer["strategy_options"] = options
    trainer = {k: v for k, v in (("accelerator", accelerator), ("devices", devices), ("num_nodes", num_nodes))
               if v is not None}
    if trainer:
        layer["trainer"] = trainer
        by_flag.update({f"trainer.{k}": f"--{k.replace('_', '-')}" for k in trainer})
    check_owned_overrides(overrides, {key: f"{flag} sets it too; give one of the two" for key, flag in by_flag.items()})
    cfg = load_config(preset=preset or "small", strategies=strategies, layers=[layer], overrides=list(overrides))
    built, _ = config_strategies(cfg)  # each strategy checks the run, before any run folder; then its settings
    # are written out in the run's config
    return with_resolved_options(cfg, built)


def with_resolved_options(cfg: LifelongConfig, built: Sequence[Strategy] | None = None) -> LifelongConfig:
    """``cfg`` with each strategy's options as it uses them (:meth:`lifelong.strategy.Strategy.resolved_options`):
    the settings a class fills in written out, so that two configs of one method compare equal whichever wrote
    them out. ``built``: the strategies already built from ``cfg``."""
    built = build_strategies(cfg.strategies, cfg.strategy_options) if built is None else built
    cfg.strategy_options = {**cfg.strategy_options,
                            **{s.name: s.resolved_options(cfg.strategy_options.get(s.name) or {}) for s in built}}
    return cfg


# What names a run, chosen by its flags, never by --set (a config.yaml would name what did not run); and the presets'
# per-strategy section, merged before --set (a --set of it would change nothing).
IDENTITY_KEYS = {
    "strategies": "the run's strategies are --strategy (a comma list composes them)",
    "benchmark": "the run's benchmark is --benchmark",
    "tasks": "a custom stream's tasks are --tasks",
    "preset": "the run's size preset is --preset",
    "seed": "the run's seed is --seed",
    "strategy_overrides": "the presets' per-strategy sizes are merged before --set, so this would change nothing; "
                          "set the keys themselves (e.g. --set train.epochs_per_bucket=5)",
}


def replay_ratio_of(cfg: LifelongConfig) -> float | None:
    """The replay ratio of a config's generative-replay strategy (None when it has none)."""
    for s in cfg.strategies:
        if s in STRATEGY_FLAGS["replay_ratio"][0]:
            value = (cfg.strategy_options.get(s) or {}).get("replay_ratio")
            return None if value is None else float(value)
    return None


def natural_key(path: Path) -> list[Any]:
    """Sort key that orders seed-2 before seed-10."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name)]


# Keys a resumed run may change with --set: where and how fast it runs, never what it computes.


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

    return {"earlier": sorted(run.checkpoints.glob("bucket-*.ckpt"), key=natural_key, reverse=True),
            "needs": needs, "scan": lambda config: artifact_units(state_root), "describe": describe_resume_point}


def resume_jobs(path: str, overrides: Sequence[str] = (), *, from_previous: bool = False
            ) -> list[tuple[LifelongConfig, RunFolder, Path | None]]:
    check_resume_overrides(overrides, RESUME_KEYS)
    root = Path(path)
    if not (root / RunFolder.CONFIG).is_file() and root.is_dir():
        subs = sorted((p for p in root.iterdir() if (p / RunFolder.CONFIG).is_file()), key=natural_key)
        if subs:  # a multi-seed (or replay-ratio sweep) parent folder: resume every run in it
            return [job for s in subs for job in resume_jobs(str(s), overrides, from_previous=from_previous)]
    run = RunFolder.open(path, chapter="lifelong")
    saved, ckpt = resume_point(run, from_previous=from_previous, command=COMMAND, **resume_hooks(run))
    cfg = compose(LifelongConfig, [saved], overrides=list(overrides))
    cfg.validate()  # what --set changed at the resume
    return [(cfg, run, ckpt)]


def explain_damage(err: DamagedFileError, run: RunFolder | None) -> DamagedFileError:
    """A damaged file found during the run, with what ``--resume`` would do about it (the resume check's message)."""
    if err.advice or run is None:
        return err
    from configs.resume import plan_resume

    plan = plan_resume(run, **resume_hooks(run))
    return plan.refusal(COMMAND) if plan.damaged else err


def aggregate_runs(parent: Path, results: list[tuple[LifelongConfig, dict[str, Any]]]) -> None:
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


# -- single-task references (forward transfer) ---------------------------------------------------------------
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


