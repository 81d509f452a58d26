"""Loggers by config: CSV and TensorBoard by default, W&B (offline) and MLflow (a local file store) when named,
the same remote run after a resume, and a clear refusal of unknown or missing loggers."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from configs import ConfigError, RunFolder
from configs.run import check_loggers, make_loggers

REPO = Path(__file__).resolve().parents[1]


def test_unknown_loggers_are_refused_naming_the_accepted_ones():
    with pytest.raises(ConfigError, match="logger 'neptune' is not one of csv, tensorboard, wandb, mlflow"):
        check_loggers(["csv", "neptune"])
    assert check_loggers(None) is None and check_loggers("csv") == ("csv",)
    from lifelong.config import load_config

    with pytest.raises(ConfigError, match="config key 'trainer.loggers': logger 'comet'"):
        load_config(preset="smoke", strategies=["finetune"], overrides=["trainer.loggers=[comet]"]).validate()


def test_wandb_without_a_login_is_refused_before_the_run_and_accepted_offline_or_logged_in(tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    for key in ("WANDB_MODE", "WANDB_API_KEY", "WANDB_BASE_URL"):
        monkeypatch.delenv(key, raising=False)
    netrc = tmp_path / "netrc"
    netrc.write_text("machine example.org login someone password secret\n")
    monkeypatch.setenv("NETRC", str(netrc))
    with pytest.raises(ConfigError, match="logger 'wandb' needs a W&B login .* WANDB_MODE=offline"):
        check_loggers(["csv", "wandb"])
    netrc.write_text("machine api.wandb.ai login user password 0123456789abcdef\n")
    assert check_loggers(["csv", "wandb"]) == ("csv", "wandb")
    netrc.unlink()
    monkeypatch.setenv("WANDB_MODE", "offline")
    assert check_loggers(["wandb"]) == ("wandb",)


def test_the_default_is_csv_and_tensorboard_where_installed(tmp_path):
    run = RunFolder.create(tmp_path / "run", prefix="run")
    kinds = [type(logger).__name__ for logger in make_loggers(run)]
    assert "CSV" in kinds[0]
    try:
        import tensorboard  # noqa: F401
    except ImportError:
        assert len(kinds) == 1
    else:
        assert kinds[1] == "TensorBoardLogger"


def test_wandb_offline_and_mlflow_file_store_log_a_memory_run_and_keep_their_run_on_resume(tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    mlflow = pytest.importorskip("mlflow")
    run = tmp_path / "run"
    env = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true", "PYTHONPATH": str(REPO),
           "LONGHORIZON_CACHE": str(tmp_path / "cache")}
    env.pop("MLFLOW_TRACKING_URI", None)
    out = subprocess.run([sys.executable, "-m", "memory.fit", "--task", "hallway", "--method", "vanilla", "--preset",
                          "smoke", "--run-dir", str(run), "--set", "train.epochs=1", "--set", "data.workers=0",
                          "--set", "eval.trials=2", "--set", "trainer.loggers=[csv,wandb,mlflow]"],
                         cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert (run / "logs" / "csv" / "metrics.csv").is_file()
    offline = list((run / "logs" / "wandb").glob("offline-run-*"))
    wandb_id = (run / "logs" / "wandb-id").read_text().strip()
    assert len(offline) == 1 and offline[0].name.endswith(wandb_id) and list(offline[0].glob("*.wandb"))
    for key, value in (("WANDB_MODE", "offline"), ("WANDB_SILENT", "true"), ("MLFLOW_ALLOW_FILE_STORE", "true")):
        monkeypatch.setenv(key, value)
    client = mlflow.tracking.MlflowClient(tracking_uri=(run / "logs" / "mlruns").resolve().as_uri())
    run_id = (run / "logs" / "mlflow-run-id").read_text().strip()
    history = client.get_metric_history(run_id, "loss/il_epoch")
    assert history and all(m.value > 0 for m in history)
    # a resumed run logs into the same W&B run and the same MLflow run
    again = make_loggers(RunFolder.open(run), ["wandb", "mlflow"])
    assert again[0]._id == wandb_id and again[1].run_id == run_id
