"""Damaged run folders (a file cut short from outside): the file checks, and both front doors on --resume refusing in
one line naming the file (exit 2, no traceback) or, with --from-previous, falling back on an earlier point and ending
with the results of an uninterrupted run."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from test_lifelong_fit import common, demo_cache  # noqa: F401 (demo_cache is a fixture)
from test_memory_fit import FAST, REPO, _comparable, env  # noqa: F401 (env is a fixture)

from callbacks.checkpoint import AtomicCheckpointIO
from configs import RunFolder
from configs.integrity import file_problem
from lifelong.data import save_tensordict

TDGR = "strategy_state/TDGRStrategy__name____tdgr__"


def cut(path: Path) -> None:
    """Cut a file (or a memmap folder's largest file) to half its size, as a full disk or a stopped copy would."""
    if path.is_dir():
        path = max(path.glob("*.memmap"), key=lambda p: p.stat().st_size)
    os.truncate(path, path.stat().st_size // 2)


def cli(chapter: str, *args: str, env_: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", f"{chapter}.fit", *args], cwd=REPO, env=env_, capture_output=True,
                          text=True, timeout=1200)


def refused(out: subprocess.CompletedProcess, *names: str) -> str:
    """The one error line of a refused resume, after checking the exit code and that no traceback was printed."""
    assert out.returncode == 2, out.stderr[-3000:]
    assert "Traceback" not in out.stderr, out.stderr[-3000:]
    (line,) = [l for l in out.stderr.splitlines() if "error:" in l]
    for name in names:
        assert name in line, line
    return line


def weights(run: Path) -> dict[str, torch.Tensor]:
    return torch.load(run / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)["state_dict"]


def same_weights(a: Path, b: Path) -> bool:
    wa, wb = weights(a), weights(b)
    return wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)


def copy_run(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


# -- the checks, on their own ---------------------------------------------------------------------------------------
def test_last_checkpoint_is_kept_as_last_prev_when_replaced(tmp_path):
    io = AtomicCheckpointIO()
    io.save_checkpoint({"epoch": 0}, tmp_path / "last.ckpt")
    assert not (tmp_path / "last.prev.ckpt").exists()
    io.save_checkpoint({"epoch": 1}, tmp_path / "last.ckpt")
    io.save_checkpoint({"epoch": 9}, tmp_path / "bucket-01.ckpt")  # other checkpoints keep no second file
    io.save_checkpoint({"epoch": 9}, tmp_path / "bucket-01.ckpt")
    assert torch.load(tmp_path / "last.ckpt")["epoch"] == 1 and torch.load(tmp_path / "last.prev.ckpt")["epoch"] == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bucket-01.ckpt", "last.ckpt", "last.prev.ckpt"]


def test_each_kind_of_cut_file_is_told_from_a_whole_one(tmp_path):
    ckpt = tmp_path / "a.ckpt"
    torch.save({"w": torch.randn(1000)}, ckpt)
    assert file_problem(ckpt) is None
    cut(ckpt)
    assert "cut short" in file_problem(ckpt)
    folder = save_tensordict(TensorDict({"observation": torch.randn(100, 39) + 5}, batch_size=[100]), tmp_path / "r")
    assert file_problem(folder) is None
    cut(folder)
    # TensorDict.load_memmap would read this folder back padded with zeros; the check names the short file
    assert file_problem(folder) == "observation.memmap holds 7,800 of 15,600 bytes"
    run = RunFolder.create(tmp_path / "run", prefix="x")
    run.save_config({"seed": 1, "train": {"lr": 0.001, "epochs": 3}})
    assert run.load_config() == {"seed": 1, "train": {"lr": 0.001, "epochs": 3}}
    text = run.config_path.read_text()
    for n in (len(text) - 20, text.index("epochs: 3") + len("epochs: ")):  # in the seal line; at a line end
        run.config_path.write_text(text[:n])
        assert "cut short" in file_problem(run.config_path)
    (tmp_path / "old.yaml").write_text("seed: 1\ntrain:\n  lr: 0.001\n")  # written before configs were sealed
    assert file_problem(tmp_path / "old.yaml") is None


def _ckpt(epoch: int, config: dict) -> dict:
    return {"epoch": epoch, "global_step": 10 * (epoch + 1), "state_dict": {"w": torch.full((3,), float(epoch))},
            "loops": {}, "run_config": config}


def test_resume_point_falls_back_restores_the_config_and_sets_aside_without_deleting(tmp_path, capsys):
    from configs.resume import resume_point

    config = {"seed": 1, "train": {"lr": 0.001}}
    run = RunFolder.create(tmp_path / "run", prefix="x")
    run.save_config(config)
    io = AtomicCheckpointIO()
    for epoch in range(3):
        io.save_checkpoint(_ckpt(epoch, config), run.checkpoints / "last.ckpt")
    assert resume_point(run, from_previous=False, command="fit") == (config, run.checkpoints / "last.ckpt")
    cut(run.checkpoints / "last.ckpt")
    cut(run.config_path)
    with pytest.raises(Exception, match=r"config.yaml of run folder .* cannot be read .*also damaged: "
                                        r"checkpoints/last.ckpt.*--from-previous to restore config.yaml from "
                                        r"checkpoints/last.prev.ckpt and continue from checkpoints/last.prev.ckpt "
                                        r"\(after epoch 2, step 20\)"):
        resume_point(run, from_previous=False, command="fit")
    assert resume_point(run, from_previous=True, command="fit") == (config, run.checkpoints / "last.ckpt")
    assert torch.load(run.checkpoints / "last.ckpt")["epoch"] == 1  # the earlier point is the resume point now
    assert run.load_config() == config and file_problem(run.config_path) is None
    assert {p.name for p in (run.path / "set-aside").rglob("*") if p.is_file()} == {"config.yaml", "last.ckpt"}
    assert "continuing from checkpoints/last.prev.ckpt" in capsys.readouterr().err


def test_a_needed_file_that_is_gone_is_refused_not_restarted_from_scratch(tmp_path):
    from configs import DamagedFileError
    from configs.resume import resume_point

    run = RunFolder.create(tmp_path / "run", prefix="x")
    run.save_config({"seed": 1})
    AtomicCheckpointIO().save_checkpoint(_ckpt(0, {"seed": 1}), run.checkpoints / "last.ckpt")
    needs = lambda config, ckpt, newest: [run.path / "strategy_state" / "generator-bucket-01.ckpt"]  # noqa: E731
    with pytest.raises(DamagedFileError, match="generator-bucket-01.ckpt .*cannot be read \\(missing\\); no resume "
                                               "point of the run does without it"):
        resume_point(run, from_previous=True, command="fit", needs=needs)


# -- lifelong: a t-DGR run killed during its second bucket's generator training -----------------------------------
# one rollout worker and no replay-quality probe: only the time of the four runs is cut, not a code path they test
LIFELONG = ["--strategy", "tdgr", "--set", "train.epochs_per_bucket=2", "--set", "eval.workers=1",
            "--set", "strategy_options.tdgr.generator_ckpt_every=10", "--set", "strategy_options.tdgr.quality_demos=0"]


@pytest.fixture(scope="module")
def lifelong_runs(demo_cache, tmp_path_factory):  # noqa: F811
    """An uninterrupted run and the same run killed while training bucket 2's generator (last.ckpt: bucket 2's first
    epoch; last.prev.ckpt: bucket 1's end)."""
    root = tmp_path_factory.mktemp("lifelong")
    args = common(demo_cache, root, *LIFELONG)
    ref, killed = root / "ref", root / "killed"
    out = cli("lifelong", *args, "--run-dir", str(ref))
    assert out.returncode == 0, out.stderr[-3000:]
    proc = subprocess.Popen([sys.executable, "-m", "lifelong.fit", *args, "--run-dir", str(killed)], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    scratch = killed / TDGR / "bucket-02" / "generator-train" / "last.ckpt"
    deadline = time.time() + 1200
    while not scratch.exists():
        assert proc.poll() is None and time.time() < deadline, "the run ended before bucket 2's generator training"
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert (killed / "checkpoints" / "last.prev.ckpt").is_file() and not (killed / "metrics.json").exists()
    return ref, killed


@pytest.mark.slow
@pytest.mark.timeout(2400)  # the first test also makes both runs of the fixture
@pytest.mark.parametrize("damaged, earlier", [
    ("checkpoints/last.ckpt", "checkpoints/last.prev.ckpt (after epoch 2, step"),
    ("config.yaml", "restore config.yaml from checkpoints/last.ckpt"),
    (f"{TDGR}/bucket-02/generator-train/last.ckpt", "redo what the damaged files held"),
])
def test_lifelong_refuses_a_damaged_file_then_falls_back_with_from_previous(lifelong_runs, tmp_path, damaged, earlier):
    ref, killed = lifelong_runs
    run = copy_run(killed, tmp_path / "run")
    cut(run / damaged)
    line = refused(cli("lifelong", "--resume", str(run)), damaged, "--from-previous", earlier)
    assert line.startswith("lifelong.fit: error: ") and "start over" in line
    out = cli("lifelong", "--resume", str(run), "--from-previous")
    assert out.returncode == 0, out.stderr[-3000:]
    assert f"moved {damaged}" in out.stderr and (run / "set-aside" / damaged).exists()
    assert json.loads((run / "metrics.json").read_text()) == json.loads((ref / "metrics.json").read_text())
    assert same_weights(ref, run)
    if damaged == "config.yaml":  # restored, sealed, with the settings the run was made with
        assert RunFolder(run).load_config() == RunFolder(ref).load_config()


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_lifelong_damaged_generator_no_point_does_without_is_refused_even_with_from_previous(lifelong_runs, tmp_path):
    _, killed = lifelong_runs
    run = copy_run(killed, tmp_path / "run")
    gen = f"{TDGR}/generator-bucket-01.ckpt"
    cut(run / gen)
    for flags in ([], ["--from-previous"]):
        line = refused(cli("lifelong", "--resume", str(run), *flags), gen, "no resume point of the run does without it",
                       "start over with a new --run-dir")
        assert "--from-previous" not in line
    assert (run / gen).is_file() and not (run / "set-aside").exists()  # nothing moved or overwritten


# -- memory: a finished run whose best weights are its last epoch's (train.select=val-loss) ------------------------
@pytest.fixture(scope="module")
def memory_run(env, tmp_path_factory):  # noqa: F811
    run = tmp_path_factory.mktemp("memory") / "best"
    out = subprocess.run([sys.executable, "-m", "memory.fit", "--task", "hallway", "--method", "attention-tuner",
                          "--preset", "smoke", "--run-dir", str(run), "--set", "train.epochs=3",
                          "--set", "train.select=val-loss", "--set", "eval.trials=4", *FAST],
                         env=env, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    m = json.loads((run / "metrics.json").read_text())
    assert m["selected"]["step"] == m["global_steps"], "the fall-back below needs the best epoch to be the last"
    return run


@pytest.mark.slow
@pytest.mark.parametrize("damaged", ["checkpoints/last.ckpt", "checkpoints/best.ckpt"])
def test_memory_refuses_a_damaged_checkpoint_then_falls_back_with_from_previous(memory_run, env, tmp_path, damaged):
    run = copy_run(memory_run, tmp_path / "run")
    cut(run / damaged)
    refused(cli("memory", "--resume", str(run), env_=env), damaged, "--from-previous",
            "continue from checkpoints/last.prev.ckpt (after epoch 2")
    out = cli("memory", "--resume", str(run), "--from-previous", env_=env)
    assert out.returncode == 0, out.stderr[-3000:]
    assert f"moved {damaged}" in out.stderr and (run / "set-aside" / damaged).is_file()
    a, b = (json.loads((r / "metrics.json").read_text()) for r in (memory_run, run))
    assert _comparable(a) == _comparable(b) and a["selected"] == b["selected"] and b["timing"]["resumed"]
    assert same_weights(memory_run, run)
    assert file_problem(run / "checkpoints" / "best.ckpt") is None  # redone: the last epoch wrote it again


@pytest.mark.slow
def test_memory_damaged_best_with_no_point_before_its_epoch_is_refused(memory_run, env, tmp_path):
    run = copy_run(memory_run, tmp_path / "run")
    (run / "checkpoints" / "last.prev.ckpt").unlink()  # the only point left has seen the best epoch
    cut(run / "checkpoints" / "best.ckpt")
    refused(cli("memory", "--resume", str(run), "--from-previous", env_=env), "checkpoints/best.ckpt",
            "checkpoints/last.ckpt needs it", "start over")
