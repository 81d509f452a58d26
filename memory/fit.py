"""``python -m memory.fit``: train the memory Transformer on a task, with AttentionTuner or vanilla, and evaluate it.

Presets are composed in order: ``configs/memory/base.yaml`` (the thesis' settings), ``tasks/<task>.yaml``,
``methods/<method>.yaml``, ``presets/<preset>.yaml`` (its ``per_task.<task>`` section last), then the flags
(``--annotated-fraction``, ``--annotation-noise``, ``--accelerator``) and ``--set key=value`` overrides. The resolved
config is saved in the run folder, and ``--resume RUN_DIR`` continues from it after a kill with the same results
(``--from-previous``: from an earlier checkpoint when a file of the run folder is damaged).

Run folder: ``config.yaml``, ``checkpoints/last.ckpt`` (every epoch, atomic; the one before it as ``last.prev.ckpt``;
``best.ckpt`` too with ``train.select=val-loss``), ``logs/`` (CSV, TensorBoard when
installed), ``metrics.json`` (success rate, held-out accuracy, settings), ``curves.png`` (success during training,
losses and held-out accuracy against the step) and ``attention.png`` (every head's learned
attention beside the expert matrix E, for a held-out trajectory).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from configs import (
    CONFIG_ROOT,
    DamagedFileError,
    RunFolder,
    UsageError,
    check_choice,
    check_resume_overrides,
    compose,
    load_yaml,
    quiet_library_notices,
    resume_point,
    to_dict,
)
from configs.errors import ConfigError
from configs.run import check_loggers

MEMORY_CONFIGS = CONFIG_ROOT / "memory"
COMMAND = "python -m memory.fit"

# train.select: the weights a run is evaluated with.
SELECT = ("last", "val-loss")
SELECT_MONITOR = "val/loss_il"

EXAMPLES = """\
examples:
  python -m memory.fit --task hallway --method attention-tuner --preset smoke
  python -m memory.fit --task hallway --method vanilla --preset small --seed 2 --run-dir runs/hallway-vanilla-2
  python -m memory.fit --task hallway --method attention-tuner --preset small --annotated-fraction 0.01
  python -m memory.fit --task hallway --method attention-tuner --preset paper --annotation-noise 1.0 --accelerator gpu
  python -m memory.fit --task counting --method attention-tuner --preset small --set train.lr=3e-4 --set data.n=2000
  python -m memory.fit --resume runs/hallway-attention-tuner-small-1-20250101-120000 --set train.threads=2
  python -m memory.fit --resume runs/hallway-attention-tuner-small-1-20250101-120000 --from-previous

exit codes: 0 done, 2 bad usage (unknown name, malformed config: the message names the key; a damaged run-folder
file: the message names it and what to do)
"""


# ------------------------------------------------------------------------------------------------------ config


@dataclass
class DataConfig:
    """Demonstrations: how many, from which env settings, and the annotation ablations."""

    n: int = 5000
    seed: int = 0  # dataset seed: runs of every method and seed share one dataset
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    val_fraction: float = 0.05
    annotated_fraction: float = 1.0
    annotation_noise: float = 0.0
    noise_q: bool = False  # also perturb q (the thesis' second imprecise-annotation table)
    workers: int | None = None
    cache_dir: str | None = None


@dataclass
class ModelConfig:
    """The causal Transformer (thesis appendix)."""

    d_model: int = 512
    n_layers: int = 4
    n_heads: int = 2
    d_ff: int = 2048
    dropout: float = 0.1
    max_steps: int | None = None  # positional table; default: the env's step limit


@dataclass
class TunerConfig:
    """The AttentionTuner memory loss (memory.loss.AttentionTunerConfig); lam 0 is the vanilla Transformer."""

    lam: float = 10.0
    layers: list[int] = field(default_factory=lambda: [0])
    heads: Literal["one", "all", "split"] = "one"
    head: int = 0
    self_pairs: bool = False  # see memory/tokens.py (self-pairs)
    normalise: Literal["causal", "square"] = "square"  # the thesis scale (memory/loss.py)
    rows: Literal["all", "obs"] = "all"
    split_mode: Literal["interleave", "contiguous"] = "interleave"
    recall: Literal["observations", "tokens"] | None = None  # None: the task's own (memory/tokens.py, recall)


@dataclass
class TrainConfig:
    """Optimisation (thesis: Adam 1e-4, betas (0.9, 0.999), eps 1e-8, batch 64; epochs per task and method)."""

    epochs: int | None = None
    epochs_by_method: dict[str, int] = field(default_factory=dict)
    batch_size: int = 64
    lr: float = 1e-4
    betas: list[float] = field(default_factory=lambda: [0.9, 0.999])
    eps: float = 1e-8
    weight_decay: float = 0.0
    lr_schedule: str = "constant"  # constant (the thesis) | cosine: annealed to 0 over the run's steps, per step
    select: str = "last"  # which weights are evaluated: last (the thesis) | val-loss: the epoch with the lowest
                          # held-out imitation loss (val/loss_il), kept as checkpoints/best.ckpt
    accelerator: str = "auto"
    precision: str = "32-true"
    threads: int | None = None  # torch threads in the main process; default every core
    val_every_n_epochs: int = 1
    log_every_n_steps: int = 10
    gradient_clip_val: float | None = None  # clip the gradient norm (None: off, as in the thesis)
    progress_bar: bool | None = None  # default: when stderr is a terminal
    loggers: list[str] | None = None  # csv, tensorboard, wandb, mlflow; None: csv, and tensorboard when installed


@dataclass
class EvalConfig:
    """Success rate by rollouts (thesis: 1000 trials)."""

    trials: int = 1000
    workers: int | None = None  # default every core
    wave: int = 64
    every_n_epochs: int = 0  # also a quick in-process success estimate during training (0: off)
    trials_during_training: int = 100
    # A bounded key-value cache for the rollouts (memory/cache.py); cache_tokens None keeps every token (the thesis).
    cache_tokens: int | None = None
    cache_policy: str = "attention"  # attention | recency
    cache_window: int | None = None  # recent tokens always kept (default cache_tokens // 2)
    cache_heads: str = "tuned"  # tuned: the tuned head, (tuner.layers[0], tuner.head) | all: every head's mean
    cache_score: str = "max"  # max | sum of the attention a token has received


@dataclass
class MemoryConfig:
    task: str = "hallway"
    method: str = "attention-tuner"
    preset: str = "paper"
    seed: int = 1
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    tuner: TunerConfig = field(default_factory=TunerConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    plots: bool = True

    def epochs(self) -> int:
        if self.train.epochs is not None:
            return self.train.epochs
        if self.method in self.train.epochs_by_method:
            return self.train.epochs_by_method[self.method]
        raise ConfigError(f"config key 'train.epochs' is not set and 'train.epochs_by_method' has no {self.method!r}")

    def validate(self) -> None:
        from memory.module import LR_SCHEDULES

        checks = [
            ("data.n", self.data.n >= 2, "must be >= 2"),
            ("data.val_fraction", 0.0 <= self.data.val_fraction < 1.0, "must be in [0, 1)"),
            ("data.annotated_fraction", 0.0 <= self.data.annotated_fraction <= 1.0, "must be in [0, 1]"),
            ("data.annotation_noise", self.data.annotation_noise >= 0.0, "must be >= 0"),
            ("train.batch_size", self.train.batch_size >= 1, "must be >= 1"),
            ("train.lr", self.train.lr > 0, "must be > 0"),
            ("train.betas", len(self.train.betas) == 2, "must hold two numbers"),
            ("train.lr_schedule", self.train.lr_schedule in LR_SCHEDULES, f"must be one of {', '.join(LR_SCHEDULES)}"),
            ("train.select", self.train.select in SELECT, f"must be one of {', '.join(SELECT)}"),
            ("model.d_model", self.model.d_model % max(1, self.model.n_heads) == 0, "must be divisible by n_heads"),
            ("eval.trials", self.eval.trials >= 0, "must be >= 0"),
            ("tuner.lam", self.tuner.lam >= 0, "must be >= 0"),
        ]
        for key, ok, why in checks:
            if not ok:
                raise ConfigError(f"config key {key!r} {why}, got {_get(self, key)!r}")
        for layer in self.tuner.layers:
            if not 0 <= layer < self.model.n_layers:
                raise ConfigError(f"config key 'tuner.layers' holds layer {layer}, but model.n_layers is "
                                  f"{self.model.n_layers}")
        if self.tuner.heads == "one" and not 0 <= self.tuner.head < self.model.n_heads:
            raise ConfigError(f"config key 'tuner.head' is {self.tuner.head}, but model.n_heads is "
                              f"{self.model.n_heads}")
        try:
            check_loggers(self.train.loggers)
        except ConfigError as err:
            raise ConfigError(f"config key 'train.loggers': {err}") from None
        try:  # the policy keys are checked with or without a budget
            cache_budget(self, tokens=self.eval.cache_tokens if self.eval.cache_tokens is not None else 1 << 20)
        except ValueError as err:
            raise ConfigError(f"config key 'eval.cache_*': {err}") from None
        if self.train.select == "val-loss" and not self.data.val_fraction > 0:
            raise ConfigError("config key 'train.select' is 'val-loss', which needs held-out trajectories, but "
                              "'data.val_fraction' is 0")
        self.epochs()


def cache_budget(cfg: MemoryConfig, tokens: int | None | str = "config", policy: str | None = None):
    """The rollouts' :class:`memory.cache.CacheBudget` from ``eval.cache_*`` (None: every token is kept).

    ``tokens`` and ``policy`` replace the config's (``memory.evaluate`` sweeps them over one trained run).
    """
    from memory.cache import CacheBudget

    e = cfg.eval
    tokens = e.cache_tokens if tokens == "config" else tokens
    if tokens is None:
        return None
    if e.cache_heads not in ("tuned", "all"):
        raise ValueError(f"cache heads must be 'tuned' or 'all', got {e.cache_heads!r}")
    heads = "all" if e.cache_heads == "all" else ((cfg.tuner.layers[0] if cfg.tuner.layers else 0, cfg.tuner.head),)
    return CacheBudget(tokens=tokens, policy=policy or e.cache_policy, window=e.cache_window, heads=heads,
                       score=e.cache_score)


def _get(obj: Any, dotted: str) -> Any:
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


def _names(folder: str) -> list[str]:
    return sorted(p.stem for p in (MEMORY_CONFIGS / folder).glob("*.yaml"))


def accepted_tasks() -> list[str]:
    from memory.data.tasks import TASKS

    return [t for t in _names("tasks") if t in TASKS]


# Keys a resumed run may change: where and how fast it runs, never what it computes.
RESUME_KEYS = frozenset({"train.accelerator", "train.threads", "train.progress_bar", "eval.workers", "data.workers"})


def resume_config(saved: dict[str, Any], overrides: list[str] | tuple[str, ...] = (), *,
                  accelerator: str | None = None) -> MemoryConfig:
    """The saved config of a run folder, with hardware-only overrides (:data:`RESUME_KEYS`) applied.

    Raises:
        UsageError: an override of any other key (naming it and the accepted ones).
        ConfigError: a malformed saved config or override value, naming the key.
    """
    check_resume_overrides(overrides, RESUME_KEYS)
    extra = {"train": {"accelerator": accelerator}} if accelerator is not None else {}
    cfg = compose(MemoryConfig, [saved, extra], overrides=list(overrides))
    cfg.validate()
    return cfg


def build_config(
    *,
    task: str,
    method: str,
    preset: str,
    seed: int = 1,
    overrides: list[str] | tuple[str, ...] = (),
    extra: dict[str, Any] | None = None,
) -> MemoryConfig:
    """Compose the presets of a run (see the module docstring) into a validated :class:`MemoryConfig`.

    Raises:
        UsageError: an unknown task, method or preset (listing the accepted ones).
        ConfigError: a malformed config, naming the key.
    """
    check_choice(task, accepted_tasks(), what="task")
    check_choice(method, _names("methods"), what="method")
    check_choice(preset, _names("presets"), what="preset")
    preset_layer = load_yaml(MEMORY_CONFIGS / "presets" / f"{preset}.yaml")
    per_task = preset_layer.pop("per_task", {}) or {}
    if not isinstance(per_task, dict):
        raise ConfigError(f"config key 'per_task' of preset {preset!r} must be a mapping")
    layers: list[Any] = [
        MEMORY_CONFIGS / "base.yaml",
        MEMORY_CONFIGS / "tasks" / f"{task}.yaml",
        MEMORY_CONFIGS / "methods" / f"{method}.yaml",
        preset_layer,
        per_task.get(task, {}) or {},
        {"task": task, "method": method, "preset": preset, "seed": seed},
        extra or {},
    ]
    cfg = compose(MemoryConfig, layers, overrides=list(overrides))
    cfg.validate()
    return cfg


# ----------------------------------------------------------------------------------------------------- running


class SeededBatchSampler:
    """Shuffled batches whose order depends only on ``(seed, epoch)``.

    Lightning creates (and prefetches from) the training iterator before it calls ``set_epoch`` and before
    ``on_train_epoch_start``, so a sampler drawing from the global RNG, or reading its epoch from ``set_epoch``
    alone, would shuffle the first epoch after a resume differently. This one takes its epoch from ``start_epoch``
    (the resumed epoch), counts epochs itself, and checks that Lightning agrees.
    """

    def __init__(self, indices, *, batch_size: int, seed: int, start_epoch: int = 0) -> None:
        import torch

        self.indices = torch.as_tensor(indices, dtype=torch.long)
        self.batch_size, self.seed = int(batch_size), int(seed)
        self.next_epoch = int(start_epoch)
        self.started: int | None = None  # the epoch of the iteration begun last
        self.sampler = self  # Lightning calls set_epoch on batch_sampler.sampler

    def set_epoch(self, epoch: int) -> None:
        if self.started == epoch:
            return  # the iterator of this epoch was made (and prefetched from) before Lightning said so
        if self.started is not None and self.started != epoch - 1:
            raise RuntimeError(f"sampler shuffled for epoch {self.started} but Lightning runs epoch {epoch}")
        self.next_epoch = int(epoch)

    def __len__(self) -> int:
        return -(-len(self.indices) // self.batch_size)

    def __iter__(self):
        import torch

        epoch = self.started = self.next_epoch
        self.next_epoch += 1
        gen = torch.Generator().manual_seed((self.seed * 1_000_003 + epoch * 7919 + 17) % (2**62))
        order = self.indices[torch.randperm(len(self.indices), generator=gen)]
        for i in range(0, len(order), self.batch_size):
            yield order[i : i + self.batch_size].tolist()


def _ckpt_next_epoch(path: Path) -> int:
    from configs.integrity import read_torch

    ckpt = read_torch(path)
    return int(ckpt["loops"]["fit_loop"]["epoch_progress"]["current"]["processed"])


def _best_score(ckpt: dict[str, Any]) -> float | None:
    """The best ``val/loss_il`` a checkpoint's best-checkpoint callback had seen (None: none, or no such callback)."""
    state = next((v for k, v in (ckpt.get("callbacks") or {}).items() if SELECT_MONITOR in k), {})
    score = state.get("best_model_score")
    return None if score is None else float(score)


def resume_hooks(run_dir: RunFolder) -> dict[str, Any]:
    """How ``--resume`` checks a memory run folder (:func:`configs.resume.plan_resume`).

    With ``train.select=val-loss`` a checkpoint needs ``best.ckpt`` unless a later epoch beat its best score (the
    newest checkpoint's best is lower): resuming from it redoes that epoch, which writes ``best.ckpt`` again.
    """
    best = run_dir.checkpoints / "best.ckpt"

    def selects_best(config: Any) -> bool:
        return (config.get("train") or {}).get("select") == "val-loss"

    def needs(config: Any, ckpt: Any, newest: Any) -> list[Path]:
        score = _best_score(ckpt)
        return [best] if selects_best(config) and score is not None and score == _best_score(newest) else []

    return {"needs": needs, "scan": lambda config: [best] if selects_best(config) and best.exists() else []}


def prepare_data(cfg: MemoryConfig, *, progress: bool = True):
    """The dataset of a config, with its ablations applied, and a record of what was done."""
    from memory.data.ablations import keep_annotated_fraction, perturb_pairs
    from memory.data.generation import generate_dataset

    ds = generate_dataset(
        cfg.task, n=cfg.data.n, seed=cfg.data.seed, env_kwargs=cfg.data.env_kwargs, workers=cfg.data.workers,
        cache_dir=cfg.data.cache_dir, progress=progress,
    )
    original = ds
    info: dict[str, Any] = {"dataset": str(ds.root), "dataset_checksum": ds.manifest.get("checksum"),
                            "trajectories": len(ds), "mean_length": float(ds.lengths.float().mean()),
                            "max_length": ds.max_length}
    if cfg.data.annotated_fraction < 1.0:
        if cfg.data.annotated_fraction == 0.0:
            ds = ds.with_pairs(ds.pairs[:0], ds.annotated & False)
            realised = 0.0
        else:
            ds, realised = keep_annotated_fraction(ds, cfg.data.annotated_fraction, seed=cfg.data.seed + 101)
        info["annotated_fraction_realised"] = realised
    else:
        info["annotated_fraction_realised"] = float(ds.annotated.float().mean())
    if cfg.data.annotation_noise > 0:
        ds, stats = perturb_pairs(ds, cfg.data.annotation_noise, seed=cfg.data.seed + 202, perturb_q=cfg.data.noise_q)
        info["annotation_noise_stats"] = stats
    return ds, original, info


def _env_max_steps(cfg: MemoryConfig) -> int:
    from memory.data.tasks import make_task_env

    env = make_task_env(cfg.task, **cfg.data.env_kwargs)
    try:
        return int(getattr(env.unwrapped, "max_steps", 0)) or 1024
    finally:
        env.close()


def run(cfg: MemoryConfig, run_dir: RunFolder, *, resume: bool = False) -> dict[str, Any]:
    """Train, evaluate, plot and write ``metrics.json``; returns the metrics."""
    import lightning.pytorch as pl
    import torch
    from torch.utils.data import DataLoader

    from callbacks.checkpoint import AtomicCheckpointIO, SavedConfig, best_checkpoint_callback, last_checkpoint_callback
    from callbacks.guards import EpochSeed, NaNGuard
    from configs import make_loggers
    from memory.data.tasks import TASKS
    from memory.module import MemoryImitation
    from memory.rollout import eval_seeds, evaluate

    torch.set_num_threads(cfg.train.threads or os.cpu_count() or 1)
    # Adam's decaying second moments turn denormal after some thousand steps and make CPU steps 10-15x slower
    # (measured by the lifelong runs here); flushing them to zero changes nothing that matters.
    torch.set_flush_denormal(True)
    started = time.time()
    on_cpu = cfg.train.accelerator == "cpu" or (cfg.train.accelerator == "auto" and not torch.cuda.is_available())
    if "bf16" in str(cfg.train.precision) and on_cpu and not torch.ops.mkldnn._is_mkldnn_bf16_supported():
        warnings.warn(f"train.precision={cfg.train.precision!r} on a CPU without native bfloat16 (AVX512-BF16 or "
                      "AMX): it is emulated and slower than 32-true here; set train.precision=32-true", stacklevel=1)
    interactive = sys.stderr.isatty() if cfg.train.progress_bar is None else cfg.train.progress_bar
    ds, original, data_info = prepare_data(cfg, progress=interactive)
    train_idx, val_idx = ds.split(cfg.data.val_fraction, seed=cfg.data.seed + 7)
    max_steps = cfg.model.max_steps or max(_env_max_steps(cfg), ds.max_length)
    spec = {"kind": TASKS[cfg.task].embedder, "num_actions": ds.num_actions, "obs_shape": list(ds.obs_shape),
            "d_model": cfg.model.d_model, "n_layers": cfg.model.n_layers, "n_heads": cfg.model.n_heads,
            "d_ff": cfg.model.d_ff, "dropout": cfg.model.dropout, "max_steps": max_steps}
    pl.seed_everything(cfg.seed, workers=False, verbose=False)
    tuner = dataclasses.asdict(cfg.tuner)
    tuner["layers"] = tuple(tuner["layers"])
    module = MemoryImitation(model=spec, tuner=tuner, lr=cfg.train.lr, betas=tuple(cfg.train.betas),
                             eps=cfg.train.eps, weight_decay=cfg.train.weight_decay, lr_schedule=cfg.train.lr_schedule)
    ckpt = run_dir.last_checkpoint() if resume else None
    start_epoch = _ckpt_next_epoch(ckpt) if ckpt is not None else 0
    sampler = SeededBatchSampler(train_idx, batch_size=cfg.train.batch_size, seed=cfg.seed, start_epoch=start_epoch)
    # Each DataLoader draws a base seed when its iterator is made; its own generator keeps that draw off the global
    # RNG, whose state EpochSeed sets (Lightning makes the first iterator after a resume before on_train_epoch_start).
    train_loader = DataLoader(list(range(len(ds))), batch_sampler=sampler, collate_fn=ds.collate,
                              generator=torch.Generator().manual_seed(cfg.seed))
    val_batches = [val_idx[i : i + cfg.train.batch_size].tolist() for i in range(0, len(val_idx), cfg.train.batch_size)]
    val_loader = (DataLoader(val_batches, batch_size=None, collate_fn=ds.collate,
                             generator=torch.Generator().manual_seed(cfg.seed)) if len(val_idx) else None)
    callbacks: list[Any] = [last_checkpoint_callback(run_dir.checkpoints), EpochSeed(cfg.seed), NaNGuard(),
                            SavedConfig(run_dir.load_config() if run_dir.config_path.is_file() else to_dict(cfg))]
    if cfg.train.select == "val-loss":
        callbacks.append(best_checkpoint_callback(run_dir.checkpoints, SELECT_MONITOR))
    if cfg.eval.every_n_epochs > 0:
        from callbacks.memory_eval import RolloutSuccess

        callbacks.append(RolloutSuccess(task=cfg.task, env_kwargs=cfg.data.env_kwargs,
                                        seeds=eval_seeds(cfg.seed, cfg.eval.trials_during_training),
                                        every_n_epochs=cfg.eval.every_n_epochs, wave=cfg.eval.wave))
    epochs = cfg.epochs()
    trainer = pl.Trainer(
        max_epochs=epochs,
        accelerator=cfg.train.accelerator,
        devices=1,
        precision=cfg.train.precision,
        logger=make_loggers(run_dir, cfg.train.loggers),
        callbacks=callbacks,
        plugins=[AtomicCheckpointIO()],
        default_root_dir=str(run_dir.path),
        check_val_every_n_epoch=cfg.train.val_every_n_epochs,
        num_sanity_val_steps=0,
        log_every_n_steps=cfg.train.log_every_n_steps,
        gradient_clip_val=cfg.train.gradient_clip_val,
        enable_progress_bar=interactive,
        enable_model_summary=False,
        deterministic=False,
    )
    train_started = time.time()
    trainer.fit(module, train_dataloaders=train_loader, val_dataloaders=val_loader,
                ckpt_path=str(ckpt) if ckpt is not None else None)
    train_seconds = time.time() - train_started
    selected = {"by": cfg.train.select, "step": int(trainer.global_step)}
    if cfg.train.select == "val-loss":
        selected.update(load_best(module, run_dir.checkpoints / "best.ckpt"))
    # Final numbers are recomputed from the evaluated weights (the last, or best.ckpt's), so they are the same
    # whether or not the run was resumed.
    module.eval()
    final_val: dict[str, float] = {}
    if val_loader is not None:
        # A Trainer of its own, without loggers: the last epoch's validation row is in metrics.csv already.
        final = pl.Trainer(accelerator=cfg.train.accelerator, devices=1, precision=cfg.train.precision, logger=False,
                           enable_progress_bar=False, enable_model_summary=False, enable_checkpointing=False)
        results = final.validate(module, dataloaders=val_loader, verbose=False)
        final_val = {k: float(v) for k, v in results[0].items()} if results else {}
    eval_started = time.time()
    model = module.model.cpu() if cfg.eval.workers != 0 else module.model
    result = evaluate(spec, model.state_dict(), task=cfg.task, env_kwargs=cfg.data.env_kwargs,
                      seeds=eval_seeds(cfg.seed, cfg.eval.trials), workers=cfg.eval.workers, wave=cfg.eval.wave,
                      progress=interactive, model=model, budget=cache_budget(cfg))
    eval_seconds = time.time() - eval_started
    plot_path = curves_path = None
    if cfg.plots:
        from memory.plots import plot_curves

        plot_path = plot_sample(module, original, val_idx if len(val_idx) else train_idx, cfg, run_dir.path)
        marks = ({f"evaluated weights (step {selected['step']})": selected["step"]}
                 if cfg.train.select != "last" else None)
        curves_path = plot_curves({cfg.method: run_dir.path}, run_dir.path / "curves.png",
                                  title=f"{cfg.task}, {cfg.method}, {cfg.preset} preset, seed {cfg.seed}", marks=marks)
    metrics = {
        "success_rate": result["success_rate"],
        "eval": result,
        "val_acc": final_val.get("val/acc"),
        "val_acc_memory": final_val.get("val/acc_memory"),
        "val_loss_il": final_val.get("val/loss_il"),
        "val_loss_memory": final_val.get("val/loss_memory"),
        "epochs": epochs,
        "global_steps": int(trainer.global_step),
        "selected": selected,
        "settings": {"task": cfg.task, "method": cfg.method, "preset": cfg.preset, "seed": cfg.seed,
                     "lam": cfg.tuner.lam, "annotated_fraction": cfg.data.annotated_fraction,
                     "annotation_noise": cfg.data.annotation_noise, "env_kwargs": cfg.data.env_kwargs,
                     "model": spec, "train_trajectories": len(train_idx), "val_trajectories": len(val_idx),
                     **data_info},
        "timing": {"train_seconds": train_seconds, "eval_seconds": eval_seconds,
                   "total_seconds": time.time() - started, "resumed": bool(resume and ckpt is not None)},
        "attention_plot": str(plot_path) if plot_path else None,
        "curves_plot": str(curves_path) if curves_path else None,
    }
    run_dir.write_metrics(metrics)
    return metrics


def load_best(module, path: Path) -> dict[str, Any]:
    """Load the weights of ``best.ckpt`` (train.select=val-loss) into ``module``; returns their step and score.

    Raises:
        FileNotFoundError: no best checkpoint (the run never validated), naming the path.
        DamagedFileError: the best checkpoint cannot be read.
    """
    from configs.integrity import read_torch

    if not path.is_file():
        raise FileNotFoundError(f"train.select is 'val-loss' but there is no best checkpoint at {path} "
                                f"(no validation epoch ran)")
    ckpt = read_torch(path)
    module.load_state_dict(ckpt["state_dict"])
    state = next((v for k, v in ckpt.get("callbacks", {}).items() if SELECT_MONITOR in k), {})
    score = state.get("best_model_score")
    return {"step": int(ckpt["global_step"]), "epoch": int(ckpt["epoch"]),
            SELECT_MONITOR: float(score) if score is not None else None}


def plot_sample(module, ds, indices, cfg: MemoryConfig, folder: Path) -> Path:
    """Draw every head's attention on a held-out annotated trajectory beside its E (``attention.png``)."""

    from memory.plots import expert_of, plot_attention

    candidates = [int(i) for i in indices if bool(ds.annotated[int(i)]) and len(ds.pairs_of(int(i)))]
    i = candidates[0] if candidates else int(indices[0])
    batch = ds.collate([i])
    maps = module.attention_maps(batch.to(module.device))
    length = int(ds.lengths[i])
    expert = expert_of(ds.pairs_of(i), length, self_pairs=cfg.tuner.self_pairs, recall=cfg.tuner.recall or ds.recall)
    title = f"{cfg.task}, {cfg.method} (lam {cfg.tuner.lam:g}), seed {cfg.seed}: trajectory {i}, {length} steps"
    return plot_attention({k: v[0] for k, v in maps.items()}, expert, length=length,
                          path=folder / "attention.png", title=title)


# --------------------------------------------------------------------------------------------------------- CLI


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m memory.fit",
        description="Train a causal Transformer by imitation on a memory task (LTMB: hallway, ordering, counting; "
        "Memory Gym: mortar-mayhem, mystery-path, searing-spotlights), with the AttentionTuner memory loss "
        "(--method attention-tuner, lam 10) or without it (--method vanilla, lam 0), then measure its success rate "
        "by rollouts. Presets: smoke (a minute), small (under an hour on 2 CPU cores), paper (the thesis' sizes; "
        "for a GPU).",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--task", help=" | ".join(accepted_tasks()) + " (Memory Gym tasks need memory-gym, see README)")
    p.add_argument("--method", help="attention-tuner | vanilla")
    p.add_argument("--preset", default=None, help="smoke | small | paper (default: paper)")
    p.add_argument("--seed", type=int, default=None,
                   help="run seed: weights, shuffling, evaluation episodes (default 1)")
    p.add_argument("--run-dir", default=None,
                   help="the run folder to create (default runs/<task>-<method>-<preset>-<seed>-<time>)")
    p.add_argument("--resume", metavar="RUN_DIR", default=None,
                   help="continue a killed run from its last checkpoint, with its saved config (only --accelerator "
                        "and hardware --set keys may change: train.threads, eval.workers, ...)")
    p.add_argument("--from-previous", action="store_true",
                   help="with --resume: when a file of the run folder is damaged (cut short by a full disk or a "
                        "stopped copy), move it to RUN_DIR/set-aside/ and continue from the newest earlier checkpoint "
                        "that does without it (last.prev.ckpt), restoring config.yaml from the checkpoint; without it "
                        "such a run is refused, naming the file")
    p.add_argument("--annotated-fraction", type=float, default=None, metavar="F",
                   help="keep pairs on only this fraction of trajectories (0..1; thesis ablation: 0.001..1)")
    p.add_argument("--annotation-noise", type=float, default=None, metavar="SIGMA",
                   help="perturb p of every pair by rounded Gaussian noise of this std (data.noise_q=true: q too)")
    p.add_argument("--accelerator", default=None, help="Lightning accelerator: auto | cpu | gpu | mps (default auto)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override any config key, e.g. --set train.lr=1e-3 --set data.env_kwargs.length=5")
    return p


def main(argv: list[str] | None = None) -> int:
    quiet_library_notices()
    args = parser().parse_args(argv)
    try:
        if args.from_previous and not args.resume:
            raise UsageError("--from-previous goes with --resume RUN_DIR (it picks an earlier resume point)")
        if args.resume:
            given = [f for f in ("task", "method", "preset", "seed", "run_dir", "annotated_fraction",
                                 "annotation_noise") if getattr(args, f) is not None]
            if given:
                raise UsageError(f"--resume takes the config saved in the run folder; drop "
                                 f"{', '.join('--' + g.replace('_', '-') for g in given)}")
            folder = RunFolder.open(args.resume)
            saved, _ = resume_point(folder, from_previous=args.from_previous, command=COMMAND, **resume_hooks(folder))
            cfg = resume_config(saved, args.overrides, accelerator=args.accelerator)
            resume = True
        else:
            if not args.task or not args.method:
                raise UsageError("--task and --method are required (or --resume RUN_DIR); see --help")
            extra: dict[str, Any] = {}
            if args.annotated_fraction is not None:
                extra.setdefault("data", {})["annotated_fraction"] = args.annotated_fraction
            if args.annotation_noise is not None:
                extra.setdefault("data", {})["annotation_noise"] = args.annotation_noise
            if args.accelerator is not None:
                extra.setdefault("train", {})["accelerator"] = args.accelerator
            preset = args.preset or "paper"
            seed = 1 if args.seed is None else args.seed
            cfg = build_config(task=args.task, method=args.method, preset=preset, seed=seed,
                               overrides=args.overrides, extra=extra)
            folder = RunFolder.create(args.run_dir, prefix=f"{cfg.task}-{cfg.method}-{cfg.preset}-{cfg.seed}")
            folder.save_config(to_dict(cfg))
            resume = False
    except UsageError as err:
        print(f"memory.fit: error: {err}", file=sys.stderr)
        return 2
    print(f"memory.fit: run folder {folder.path}", file=sys.stderr)
    try:
        metrics = run(cfg, folder, resume=resume)
    except DamagedFileError as err:  # found during the run: with what --resume would do about it
        from configs.resume import plan_resume

        plan = plan_resume(folder, **resume_hooks(folder))
        print(f"memory.fit: error: {plan.refusal(COMMAND) if plan.damaged else err}", file=sys.stderr)
        return 2
    print(f"memory.fit: success rate {metrics['success_rate']:.3f} over {metrics['eval']['trials']} trials, "
          f"held-out accuracy {metrics['val_acc']}, metrics in {folder.metrics_path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
