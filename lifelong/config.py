"""The typed config of a lifelong run, composed from the YAML presets in ``configs/lifelong/``.

Composition order (later wins): ``base.yaml`` -> ``presets/<preset>.yaml`` -> ``strategies/<name>.yaml`` for each
selected strategy (when the file exists) -> the preset's ``strategy_overrides.<name>`` section for each selected
strategy -> command-line ``--set key=value`` items. Presets change sizes only (epochs, batch size, learning rate,
episode counts); they never change the code path.

Examples:
    >>> cfg = load_config(preset="smoke", strategies=["finetune"])
    >>> cfg.train.epochs_per_bucket, cfg.strategies
    (1, ['finetune'])
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from configs import CONFIG_ROOT, ConfigError, check_choice, check_seeds, compose, deep_merge, load_yaml
from configs.kernel import PRECISIONS, check_accelerator, resolve_precision
from configs.run import check_loggers

LIFELONG_CONFIGS = CONFIG_ROOT / "lifelong"
PRESET_NAMES: tuple[str, ...] = ("smoke", "small", "paper")


@dataclass
class DataConfig:
    """Expert demonstrations (Meta-World scripted policies), cached on disk."""

    demos_per_task: int = 100
    max_steps: int = 200
    seed: int = 0  # demonstrations are shared across run seeds, as the thesis' fixed dataset
    workers: int | None = None  # None: every core
    cache_dir: str | None = None  # None: the envs package's default cache


@dataclass
class TrainConfig:
    """The learner (thesis appendix A.1) and its optimisation."""

    epochs_per_bucket: int = 250
    batch_size: int = 32
    lr: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    eps: float = 1e-8
    weight_decay: float = 0.0
    hidden: int = 512
    layers: int = 4
    # "none": raw observations (metres, quaternions, gripper: already O(1)); "first_bucket": standardise with the
    # mean/std of the first bucket's data, frozen afterwards (never peeks at future tasks).
    observation_norm: Literal["none", "first_bucket"] = "none"
    # The env clips actions to [-1, 1]; the scripted targets are unclipped (often above 1), so the targets are
    # clipped to what the env would execute and the policy output is clipped the same way at rollout time.
    clip_actions: bool = True
    log_every_n_steps: int = 50
    # False: one Adam for the whole stream, its moments carried from bucket to bucket (the thesis' reference code
    # keeps one optimiser across tasks). True: a fresh optimiser state at every bucket start (Continual World's
    # reset_optimizer_on_task_change), so the moments of the last bucket do not steer the first steps of the next.
    reset_optimizer: bool = False


@dataclass
class EvalConfig:
    """Rollouts after each bucket and once before the first."""

    episodes: int = 100
    max_steps: int = 200
    workers: int | None = None  # None: every core
    before_first: bool = True  # row 0 of the success matrix (forward transfer needs s_i(0))
    reference_dir: str | None = None  # single-task reference cache; None: envs.cache_root() / reference


@dataclass
class TrainerConfig:
    """Lightning Trainer settings (scale-out: devices x num_nodes DDP ranks)."""

    accelerator: str = "auto"
    devices: int = 1
    num_nodes: int = 1
    precision: str = "32-true"  # a Lightning precision or auto (configs.kernel.resolve_precision), resolved once a run
    strategy: str = "auto"  # "auto" becomes "ddp" when devices * num_nodes > 1
    progress_bar: bool | None = None  # None: when stderr is a terminal (a background run's log stays readable)
    threads: int | None = None  # torch intra-op threads; None leaves torch's default
    loggers: list[str] | None = None  # csv, tensorboard, wandb, mlflow; None: csv, and tensorboard when installed


@dataclass
class LifelongConfig:
    """One lifelong run: a benchmark stream, the strategies composed on it, and every size knob."""

    seed: int = 1
    benchmark: str = "cw10"
    tasks: list[str] | None = None  # a custom stream of Meta-World tasks (benchmark "custom")
    strategies: list[str] = field(default_factory=lambda: ["finetune"])
    preset: str = "small"
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    # Keyword arguments for each strategy's constructor, by strategy name (e.g. {"ewc": {"lam": 100.0}}).
    strategy_options: dict[str, Any] = field(default_factory=dict)
    # Per-strategy size differences, applied when that strategy is selected (e.g. multitask's epochs).
    strategy_overrides: dict[str, Any] = field(default_factory=dict)

    def validate(self) -> None:
        """Refuse sizes no run can use, naming the key, its value and what is accepted.

        Raises:
            ConfigError: e.g. ``config key 'train.epochs_per_bucket' must be >= 1, got 0``.
        """
        checks = [
            ("data.demos_per_task", self.data.demos_per_task >= 1, "must be >= 1"),
            ("data.max_steps", self.data.max_steps >= 1, "must be >= 1"),
            ("train.epochs_per_bucket", self.train.epochs_per_bucket >= 1, "must be >= 1"),
            ("train.batch_size", self.train.batch_size >= 1, "must be >= 1"),
            ("train.lr", self.train.lr > 0, "must be > 0"),
            ("train.hidden", self.train.hidden >= 1, "must be >= 1"),
            ("train.layers", self.train.layers >= 1, "must be >= 1"),
            ("eval.episodes", self.eval.episodes >= 1, "must be >= 1"),
            ("eval.max_steps", self.eval.max_steps >= 1, "must be >= 1"),
            ("trainer.devices", self.trainer.devices >= 1, "must be >= 1"),
            ("trainer.num_nodes", self.trainer.num_nodes >= 1, "must be >= 1"),
            ("data.workers", self.data.workers is None or self.data.workers >= 1, "must be null (every core) or >= 1"),
            ("eval.workers", self.eval.workers is None or self.eval.workers >= 1, "must be null (every core) or >= 1"),
            ("trainer.threads", self.trainer.threads is None or self.trainer.threads >= 1,
             "must be null (torch's default) or >= 1"),
            ("trainer.precision", str(self.trainer.precision) in PRECISIONS, f"must be one of {', '.join(PRECISIONS)}"),
        ]
        for key, ok, why in checks:
            if not ok:
                section, name = key.split(".")
                raise ConfigError(f"config key {key!r} {why}, got {getattr(getattr(self, section), name)!r}")
        check_seeds(self)
        check_accelerator(self.trainer.accelerator)
        try:
            check_loggers(self.trainer.loggers)
        except ConfigError as err:
            raise ConfigError(f"config key 'trainer.loggers': {err}") from None


def preset_path(preset: str) -> Path:
    """The YAML file of a size preset; raises UsageError listing the accepted presets."""
    check_choice(preset, PRESET_NAMES, what="preset")
    return LIFELONG_CONFIGS / "presets" / f"{preset}.yaml"


def load_config(
    *,
    preset: str,
    strategies: list[str],
    layers: list[dict[str, Any]] = (),  # type: ignore[assignment]
    overrides: list[str] = (),  # type: ignore[assignment]
) -> LifelongConfig:
    """Compose base, preset, strategy presets, per-strategy overrides and command-line items.

    Args:
        preset: ``smoke``, ``small`` or ``paper``.
        strategies: selected strategy names (they pick the strategy layers and overrides).
        layers: extra mappings merged after the strategy layers (the front door's own flags).
        overrides: ``key.sub=value`` items applied last.

    Returns:
        The validated config.

    Raises:
        ConfigError: naming the bad key.
        UsageError: for an unknown preset.
    """
    merged: dict[str, Any] = deep_merge(load_yaml(LIFELONG_CONFIGS / "base.yaml"), load_yaml(preset_path(preset)))
    for name in strategies:
        path = LIFELONG_CONFIGS / "strategies" / f"{name}.yaml"
        if path.is_file():
            merged = deep_merge(merged, load_yaml(path))
    for layer in layers:
        merged = deep_merge(merged, layer)
    every = merged.get("strategy_overrides") or {}
    for name in strategies:
        if every.get(name):
            merged = deep_merge(merged, every[name])
    merged["strategy_overrides"] = {k: v for k, v in every.items() if k in strategies}  # what this run merged
    merged["preset"] = preset
    merged["strategies"] = list(strategies)
    for item in overrides:  # options of a strategy the run does not have would be saved, and never read
        key = item.split("=", 1)[0].strip()
        parts = key.split(".")
        if parts[0] == "strategy_options" and (len(parts) < 2 or parts[1] not in strategies):
            raise ConfigError(f"config key {key!r}: {parts[1] if len(parts) > 1 else 'it'} is not a strategy of "
                              f"this run; its strategies: {', '.join(strategies)}")
    cfg = compose(LifelongConfig, [merged], overrides=list(overrides))
    cfg.validate()
    cfg.trainer.precision = resolve_precision(cfg.trainer.precision, accelerator=cfg.trainer.accelerator)
    return cfg
