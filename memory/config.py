"""The memory chapter's run config: typed sections, the presets composed in order, and the resume policy.

Presets are composed in order: ``configs/memory/base.yaml`` (the thesis' settings), ``tasks/<task>.yaml``,
``methods/<method>.yaml``, ``presets/<preset>.yaml`` (its ``per_task.<task>`` section last), then the command line's
flags and ``--set key=value`` overrides (:func:`build_config`). A resumed run takes its saved config, with
hardware-only overrides (:func:`resume_config`, :data:`RESUME_KEYS`).

Examples:
    >>> cfg = build_config(task="hallway", method="attention-tuner", preset="smoke")
    >>> cfg.tuner.lam, cfg.preset
    (10.0, 'smoke')
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from configs import (
    CONFIG_ROOT,
    check_choice,
    check_owned_overrides,
    check_resume_overrides,
    check_seeds,
    compose,
    load_yaml,
)
from configs.errors import ConfigError, UsageError
from configs.kernel import PRECISIONS, RESUME_KEYS, check_accelerator, resolve_precision
from configs.run import check_loggers

MEMORY_CONFIGS = CONFIG_ROOT / "memory"
PRESETS = ("smoke", "small", "paper")
DEFAULT_PRESET = "small"

# The built-in methods (configs/memory/methods): vanilla is the memory loss off (lam 0), attention-tuner on.
METHOD_LAM = ("vanilla", "attention-tuner")

# train.select: the weights a run is evaluated with.
SELECT = ("last", "val-loss")
SELECT_MONITOR = "val/loss_il"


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
    layers: list[int] = field(default_factory=lambda: [0])  # from 0; a negative one counts from the last (-1)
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
    val_every_n_epochs: int = 1
    log_every_n_steps: int = 10
    gradient_clip_val: float | None = None  # clip the gradient norm (None: off, as in the thesis)


@dataclass
class TrainerConfig:
    """Where and how the Trainer runs, named as in the lifelong chapter's ``trainer`` section (one device)."""

    accelerator: str = "auto"
    precision: str = "32-true"  # a Lightning precision or auto (configs.kernel.resolve_precision), resolved once a run
    threads: int | None = None  # torch threads in the main process; default torch's (one per physical core)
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
    # max | sum | relative (max against an even share) of the attention a token received | key (its key against the
    # tuned head's recall query, memory/cache.py)
    cache_score: str = "max"


@dataclass
class MemoryConfig:
    task: str = "hallway"
    method: str = "attention-tuner"
    preset: str = DEFAULT_PRESET
    seed: int = 1
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    tuner: TunerConfig = field(default_factory=TunerConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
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
            ("trainer.precision", str(self.trainer.precision) in PRECISIONS,
             f"must be one of {', '.join(PRECISIONS)}"),
            ("trainer.threads", self.trainer.threads is None or self.trainer.threads >= 1,
             "must be null (torch's default) or >= 1"),
            ("model.d_model", self.model.d_model % max(1, self.model.n_heads) == 0, "must be divisible by n_heads"),
            ("eval.trials", self.eval.trials >= 0, "must be >= 0"),
            ("tuner.lam", self.tuner.lam >= 0, "must be >= 0"),
            ("tuner.lam", (self.tuner.lam == 0) == (self.method == "vanilla") or self.method not in METHOD_LAM,
             f"must be {'0 with method vanilla' if self.method == 'vanilla' else '> 0 with method ' + self.method} "
             "(the method is --method: vanilla trains without the memory loss)"),
        ]
        for key, ok, why in checks:
            if not ok:
                raise ConfigError(f"config key {key!r} {why}, got {_get(self, key)!r}")
        check_seeds(self)
        check_accelerator(self.trainer.accelerator)
        for layer in self.tuner.layers:
            if not 0 <= layer < self.model.n_layers:
                raise ConfigError(f"config key 'tuner.layers' holds layer {layer}, but model.n_layers is "
                                  f"{self.model.n_layers} (layers count from 0; -1 is the last)")
        if len(set(self.tuner.layers)) < len(self.tuner.layers):
            raise ConfigError(f"config key 'tuner.layers' names a layer twice: {self.tuner.layers}")
        if self.tuner.heads == "one" and not 0 <= self.tuner.head < self.model.n_heads:
            raise ConfigError(f"config key 'tuner.head' is {self.tuner.head}, but model.n_heads is "
                              f"{self.model.n_heads}")
        try:
            check_loggers(self.trainer.loggers)
        except ConfigError as err:
            raise ConfigError(f"config key 'trainer.loggers': {err}") from None
        from memory.cache import BudgetError

        try:  # the policy keys are checked with or without a budget
            cache_budget(self, tokens=self.eval.cache_tokens if self.eval.cache_tokens is not None else 1 << 20)
        except ValueError as err:  # a BudgetError names its setting: eval.cache_<option>
            key = f"eval.cache_{err.option}" if isinstance(err, BudgetError) else "eval.cache_*"
            raise ConfigError(f"config key {key!r}: {err}") from None
        if self.train.select == "val-loss" and not self.data.val_fraction > 0:
            raise ConfigError("config key 'train.select' is 'val-loss', which needs held-out trajectories, but "
                              "'data.val_fraction' is 0")
        if self.tuner.lam == 0:
            for key, value, neutral in (("data.annotated_fraction", self.data.annotated_fraction, 1.0),
                                        ("data.annotation_noise", self.data.annotation_noise, 0.0)):
                if value != neutral:
                    raise ConfigError(f"config key {key!r} is {value!r}, but the run trains without the memory "
                                      f"loss (lam 0, method {self.method}), which never reads the annotations: "
                                      f"leave it at {neutral!r} or use --method attention-tuner")
        self.epochs()
        self._check_env()

    def _check_env(self) -> None:
        """Build the task's environment once, so that a bad ``data.env_kwargs`` fails here, before a run folder."""
        from memory.data.tasks import make_task_env

        try:
            make_task_env(self.task, **self.data.env_kwargs).close()
        except (TypeError, ValueError) as err:
            raise ConfigError(f"config key 'data.env_kwargs': {err}") from None


def cache_budget(cfg: MemoryConfig, tokens: int | None | str = "config", policy: str | None = None):
    """The rollouts' :class:`memory.cache.CacheBudget` from ``eval.cache_*`` (None: every token is kept).

    ``tokens`` and ``policy`` replace the config's (``memory.evaluate`` sweeps them over one trained run).
    """
    from memory.cache import BudgetError, CacheBudget

    e = cfg.eval
    tokens = e.cache_tokens if tokens == "config" else tokens
    if tokens is None:
        return None
    if e.cache_heads not in ("tuned", "all"):
        raise BudgetError("heads", f"cache heads must be 'tuned' or 'all', got {e.cache_heads!r}")
    if e.cache_score == "key" and cfg.data.annotated_fraction == 0:
        raise BudgetError("score", "cache score 'key' takes its recall queries from the annotated demonstrations, "
                          "and data.annotated_fraction is 0 (none is annotated); use max, sum or relative")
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
    """The built-in tasks, then those of installed packages (``longhorizon.memory_tasks``), those that cannot be
    used included (:func:`build_config` says why)."""
    from memory.data.tasks import BUILTIN_TASKS, PLUGIN_PROBLEMS, TASKS

    return [t for t in _names("tasks") if t in TASKS] + sorted(set(TASKS) - BUILTIN_TASKS | set(PLUGIN_PROBLEMS))


def accepted_methods() -> list[str]:
    """The methods ``--method`` takes: ``configs/memory/methods/<method>.yaml``."""
    return _names("methods")


# Keys that moved from `train` to `trainer` (the lifelong chapter's name): configs saved before read the same.
MOVED_TO_TRAINER = ("accelerator", "precision", "threads", "progress_bar", "loggers")


def _migrated(saved: dict[str, Any]) -> dict[str, Any]:
    """A saved config with the hardware keys of an older ``train`` section moved to ``trainer``."""
    train = saved.get("train")
    if not isinstance(train, dict) or not any(k in train for k in MOVED_TO_TRAINER):
        return saved
    train = dict(train)
    trainer = dict(saved.get("trainer") or {})
    for key in MOVED_TO_TRAINER:
        if key in train:
            trainer.setdefault(key, train.pop(key))
    return {**saved, "train": train, "trainer": trainer}


def _moved_hint(overrides: list[str] | tuple[str, ...]) -> None:
    """Refuse ``--set train.threads=...`` and the like with where the key is now."""
    for item in overrides:
        key = item.partition("=")[0].strip()
        section, _, name = key.partition(".")
        if section == "train" and name in MOVED_TO_TRAINER:
            raise ConfigError(f"unknown config key {key!r}: it is 'trainer.{name}' (the Trainer's settings are under "
                              "trainer., as in the lifelong chapter)")


def resume_config(saved: dict[str, Any], overrides: list[str] | tuple[str, ...] = (), *,
                  accelerator: str | None = None) -> MemoryConfig:
    """The saved config of a run folder, with hardware-only overrides (:data:`RESUME_KEYS`) applied.

    Raises:
        UsageError: an override of any other key (naming it and the accepted ones).
        ConfigError: a malformed saved config or override value, naming the key.
    """
    _moved_hint(overrides)
    check_resume_overrides(overrides, RESUME_KEYS)
    extra = {"trainer": {"accelerator": accelerator}} if accelerator is not None else {}
    cfg = compose(MemoryConfig, [_migrated(saved), extra], overrides=list(overrides))
    cfg.validate()
    return cfg


# What names a run: chosen by its flags, never by --set (a config.yaml would name what did not run).
IDENTITY_KEYS = {
    "task": "the run's task is --task",
    "method": "the run's method is --method (attention-tuner: lam 10, vanilla: lam 0; tuner.lam sets another lam)",
    "preset": "the run's size preset is --preset",
    "seed": "the run's seed is --seed",
}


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
    from memory.data.tasks import BUILTIN_TASKS, PLUGIN_PROBLEMS, TASKS

    check_choice(task, accepted_tasks(), what="task")
    if task in PLUGIN_PROBLEMS:
        raise UsageError(f"task {task!r}: {PLUGIN_PROBLEMS[task]}")
    check_choice(method, accepted_methods(), what="method")
    check_choice(preset, _names("presets"), what="preset")
    _moved_hint(overrides)
    check_owned_overrides(overrides, IDENTITY_KEYS)
    preset_layer = load_yaml(MEMORY_CONFIGS / "presets" / f"{preset}.yaml")
    per_task = preset_layer.pop("per_task", {}) or {}
    if not isinstance(per_task, dict):
        raise ConfigError(f"config key 'per_task' of preset {preset!r} must be a mapping")
    layers: list[Any] = [
        MEMORY_CONFIGS / "base.yaml",
        MEMORY_CONFIGS / "tasks" / f"{task}.yaml" if task in BUILTIN_TASKS else dict(TASKS[task].config or {}),
        MEMORY_CONFIGS / "methods" / f"{method}.yaml",
        preset_layer,
        per_task.get(task, {}) or {},
        {"task": task, "method": method, "preset": preset, "seed": seed},
        extra or {},
    ]
    cfg = compose(MemoryConfig, layers, overrides=list(overrides))
    n = cfg.model.n_layers  # a negative layer counts from the last (-1: the last at any depth), saved as its index
    cfg.tuner.layers = [layer + n if -n <= layer < 0 else layer for layer in cfg.tuner.layers]
    cfg.validate()
    cfg.trainer.precision = resolve_precision(cfg.trainer.precision, accelerator=cfg.trainer.accelerator)
    return cfg
