"""Lifelong presets: paper is the thesis exactly, small the calibrated CPU size, and presets change sizes only."""

from __future__ import annotations

import dataclasses

import pytest

from configs import ConfigError, UsageError
from lifelong.config import LifelongConfig, load_config


def test_paper_is_the_thesis_appendix():
    cfg = load_config(preset="paper", strategies=["finetune"])
    t = cfg.train
    assert (t.epochs_per_bucket, t.batch_size, t.lr, tuple(t.betas), t.eps, t.weight_decay) == (
        250, 32, 1e-4, (0.9, 0.999), 1e-8, 0.0)
    assert (t.hidden, t.layers) == (512, 4)
    assert (cfg.data.demos_per_task, cfg.data.max_steps, cfg.eval.episodes, cfg.eval.max_steps) == (100, 200, 100, 200)
    assert load_config(preset="paper", strategies=["multitask"]).train.epochs_per_bucket == 500


def test_small_is_the_calibrated_cpu_size():
    cfg = load_config(preset="small", strategies=["finetune"])
    assert (cfg.train.epochs_per_bucket, cfg.train.batch_size, cfg.train.lr) == (30, 256, 1e-3)
    assert load_config(preset="small", strategies=["multitask"]).train.epochs_per_bucket == 60

    # a run's config keeps the per-strategy overrides it merged, not the other strategies' (never read)
    cfg = load_config(preset="small", strategies=["multitask", "ewc"])
    assert sorted(cfg.strategy_overrides) == ["ewc", "multitask"] and cfg.train.epochs_per_bucket == 60
    assert cfg.strategy_options["ewc"]["max_samples"] == 2048
    assert load_config(preset="small", strategies=["finetune"]).strategy_overrides == {}


def test_presets_change_sizes_only():
    sizes = {"epochs_per_bucket", "batch_size", "lr", "hidden", "log_every_n_steps"}
    base = load_config(preset="paper", strategies=["finetune"])
    for preset in ("smoke", "small"):
        cfg = load_config(preset=preset, strategies=["finetune"])
        changed = {f.name for f in dataclasses.fields(cfg.train)
                   if getattr(cfg.train, f.name) != getattr(base.train, f.name)}
        assert changed <= sizes, changed
        assert cfg.train.observation_norm == base.train.observation_norm and cfg.train.clip_actions


def test_overrides_and_errors_name_the_key():
    cfg = load_config(preset="smoke", strategies=["finetune"], overrides=["train.lr=3e-4", "eval.episodes=7"])
    assert (cfg.train.lr, cfg.eval.episodes) == (3e-4, 7)
    with pytest.raises(ConfigError, match="train.lrr"):
        load_config(preset="smoke", strategies=["finetune"], overrides=["train.lrr=1"])
    with pytest.raises(ConfigError, match="train.observation_norm"):
        load_config(preset="smoke", strategies=["finetune"], overrides=["train.observation_norm=zscore"])
    with pytest.raises(UsageError, match="accepted: smoke, small, paper"):
        load_config(preset="tiny", strategies=["finetune"])
    assert isinstance(cfg, LifelongConfig)


def test_precision_auto_is_resolved_into_the_run_config(monkeypatch):
    from configs import kernel

    monkeypatch.setattr(kernel, "native_bf16_cpu", lambda: True)
    cfg = load_config(preset="small", strategies=["tdgr"], overrides=["trainer.accelerator=cpu"])
    assert cfg.trainer.precision == "bf16-mixed"  # small asks for auto; the saved config holds what it took
    monkeypatch.setattr(kernel, "native_bf16_cpu", lambda: False)
    assert load_config(preset="small", strategies=["tdgr"],
                       overrides=["trainer.accelerator=cpu"]).trainer.precision == "32-true"
    assert load_config(preset="paper", strategies=["tdgr"]).trainer.precision == "32-true"  # the thesis' float32
    with pytest.raises(ConfigError, match="trainer.precision.*must be one of.*bf16-mixed.*got 'half'"):
        load_config(preset="smoke", strategies=["finetune"], overrides=["trainer.precision=half"])
