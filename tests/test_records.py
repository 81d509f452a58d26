"""Records keep no path of the machine a run ran on, and no checkpoints."""

from __future__ import annotations

import json

from experiments.records import PROJECT_ROOT, copy_record


def test_a_record_writes_every_machine_path_relative_and_leaves_checkpoints_out(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv("LONGHORIZON_CACHE", str(cache))
    run = tmp_path / "runs" / "memory" / "hallway-small-vanilla-1"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "last.ckpt").write_bytes(b"weights")
    (run / "metrics.json").write_text(json.dumps({"curves_plot": f"{run}/curves.png", "success_rate": 0.5}))
    venv_file = "/opt/envs/lh/lib/python3.11/site-packages/lightning/pytorch/callbacks/model_checkpoint.py"
    (run / "harness.log").write_text(
        f"attempt 1: -m memory.fit --run-dir {run} --set trainer.threads=1\n"
        f"{venv_file}:881: Checkpoint directory {run}/checkpoints exists and is not empty.\n"
        f"demonstrations from {cache}/hallway/abc\n"
        f'  File "{PROJECT_ROOT}/memory/run.py", line 10, in main\n')
    record = copy_record(run, tmp_path / "docs" / "results" / "memory" / run.name)

    assert not (record / "checkpoints").exists()
    log = (record / "harness.log").read_text()
    assert str(tmp_path) not in log and "/opt/" not in log and str(PROJECT_ROOT) not in log
    assert "--run-dir . --set" in log
    assert "site-packages/lightning/pytorch/callbacks/model_checkpoint.py:881: Checkpoint directory checkpoints " in log
    assert "demonstrations from $LONGHORIZON_CACHE/hallway/abc" in log
    assert 'File "memory/run.py", line 10' in log
    assert json.loads((record / "metrics.json").read_text())["curves_plot"] == "curves.png"
