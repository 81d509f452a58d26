"""python -m memory.fit: presets, CLI errors, end-to-end smoke runs of both methods, and kill-and-resume."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import yaml

from configs import ConfigError, UsageError, to_dict
from configs.kernel import resolve_precision
from memory.config import build_config, resume_config
from memory.fit import main

REPO = Path(__file__).resolve().parents[1]
# Smoke runs: datasets made in-process (a spawn pool costs more than 96 tiny episodes), 4 epochs for the resume test.
FAST = ["--set", "data.workers=0"]


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    return {**os.environ, "LONGHORIZON_CACHE": str(cache), "PYTHONPATH": str(REPO)}


def _fit(args, env, **kw):
    return subprocess.run([sys.executable, "-m", "memory.fit", *args], env=env, cwd=REPO, capture_output=True,
                          text=True, timeout=300, **kw)


def test_presets_resolve_to_the_thesis_settings():
    at = build_config(task="hallway", method="attention-tuner", preset="paper")
    van = build_config(task="hallway", method="vanilla", preset="paper")
    assert (at.model.d_model, at.model.n_layers, at.model.n_heads, at.model.d_ff) == (512, 4, 2, 2048)
    assert (at.train.lr, at.train.batch_size, at.train.betas, at.train.eps) == (1e-4, 64, [0.9, 0.999], 1e-8)
    assert at.data.n == 5000 and at.data.env_kwargs == {"length": 30} and at.eval.trials == 1000
    assert (at.epochs(), van.epochs(), at.tuner.lam, van.tuner.lam) == (300, 600, 10.0, 0.0)
    counting = build_config(task="counting", method="vanilla", preset="paper")
    assert counting.data.n == 10000 and counting.epochs() == 600
    assert build_config(task="ordering", method="attention-tuner", preset="paper").data.n == 5000
    small = build_config(task="hallway", method="vanilla", preset="small")
    assert small.data.env_kwargs == {"length": 10} and small.data.n == 6000 and small.model.d_model == 128
    assert small.epochs() == build_config(task="hallway", method="attention-tuner", preset="small").epochs()
    # small's deviations from the thesis (see presets/small.yaml); the paper preset keeps dropout and no clipping
    assert (small.model.dropout, small.train.gradient_clip_val) == (0.0, 1.0)
    assert (at.model.dropout, at.train.gradient_clip_val) == (0.1, None)
    assert not at.tuner.self_pairs and not small.tuner.self_pairs  # off in every preset (memory/tokens.py)
    mm = [build_config(task="mortar-mayhem", method=m, preset="small") for m in ("attention-tuner", "vanilla")]
    auto = resolve_precision("auto", accelerator="auto")  # the preset asks for auto: what this machine makes of it
    assert [(c.epochs(), c.trainer.precision, c.train.select) for c in mm] == [(200, auto, "val-loss")] * 2
    assert at.trainer.precision == "32-true"  # the paper preset keeps full precision
    over = build_config(task="hallway", method="vanilla", preset="smoke", overrides=["train.lr=0.5"])
    assert over.train.lr == 0.5
    last = [build_config(task="hallway", method="attention-tuner", preset=p, overrides=["tuner.layers=[-1]"])
            for p in ("small", "paper")]  # the last layer at any depth (the placement table's), saved as its index
    assert [c.tuner.layers for c in last] == [[1], [3]]
    with pytest.raises(ConfigError, match="names a layer twice"):
        build_config(task="hallway", method="attention-tuner", preset="small", overrides=["tuner.layers=[1,-1]"])


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--task", "maze", "--method", "vanilla"],
         "unknown task 'maze'; accepted: counting, hallway, mortar-mayhem, mystery-path, ordering, searing-spotlights"),
        (["--task", "hallway", "--method", "rnn"], "unknown method 'rnn'; accepted: attention-tuner, vanilla"),
        (["--task", "hallway", "--method", "vanilla", "--preset", "huge"],
         "unknown preset 'huge'; accepted: paper, small, smoke"),
        (["--task", "hallway", "--method", "vanilla", "--set", "train.lrr=1"], "unknown config key 'train.lrr'"),
        (["--task", "hallway", "--method", "vanilla", "--set", "train.lr=fast"],
         "config key 'train.lr' must be a number"),
        (["--task", "hallway", "--method", "vanilla", "--set", "tuner.layers=[7]"], "config key 'tuner.layers'"),
        (["--task", "hallway", "--method", "vanilla", "--annotated-fraction", "2"],
         "config key 'data.annotated_fraction'"),
        (["--task", "hallway", "--method", "vanilla", "--set", "train.lr_schedule=linear"],
         "config key 'train.lr_schedule' must be one of constant, cosine, got 'linear'"),
        (["--task", "hallway", "--method", "vanilla", "--set", "train.select=best"],
         "config key 'train.select' must be one of last, val-loss, got 'best'"),
        (["--task", "hallway", "--method", "vanilla", "--set", "train.select=val-loss", "--set", "data.val_fraction=0"],
         "'data.val_fraction' is 0"),
        (["--task", "hallway", "--method", "vanilla", "--set", "trainer.precision=half"],
         "config key 'trainer.precision' must be one of auto, 32-true"),
        (["--task", "hallway", "--method", "vanilla", "--set", "trainer.threads=-1"],
         "config key 'trainer.threads' must be null (torch's default) or >= 1, got -1"),
        (["--task", "hallway", "--method", "vanilla", "--set", "train.threads=1"],
         "unknown config key 'train.threads': it is 'trainer.threads'"),
        (["--task", "hallway", "--method", "vanilla", "--seed", "-1"],
         "config key 'seed' must be an integer in [0, 4294967295], got -1"),
        # environment settings are checked by building the env once, before any run folder
        (["--task", "counting", "--method", "vanilla", "--set", "data.env_kwargs.test_room_prob=2"],
         "config key 'data.env_kwargs': test_room_prob must be in [0, 1], got 2"),
        (["--task", "hallway", "--method", "vanilla", "--set", "data.env_kwargs.lenght=5"],
         "config key 'data.env_kwargs': make_env('hallway') got unknown keyword(s) ['lenght']; accepted: ['length',"),
        (["--task", "mortar-mayhem", "--method", "vanilla", "--set", "data.env_kwargs.frame_size=64"],
         "config key 'data.env_kwargs': frame_size must be one of (84, 42), got 64"),
        (["--task", "hallway", "--method", "vanilla", "--accelerator", "tpu"],
         "config key 'trainer.accelerator' must be one of auto, cpu, gpu, cuda, mps, got 'tpu'"),
        (["--method", "vanilla"], "--task and --method are required"),
        # what names a run is its flags' (a config.yaml would name what did not run), and a key is given once
        (["--task", "hallway", "--method", "vanilla", "--set", "method=attention-tuner"],
         "--set method: the run's method is --method"),
        (["--task", "hallway", "--method", "vanilla", "--set", "task=foo"], "--set task: the run's task is --task"),
        (["--task", "hallway", "--method", "vanilla", "--set", "preset=paper"], "--set preset: the run's size"),
        (["--task", "hallway", "--method", "vanilla", "--set", "tuner.lam=5"],
         "config key 'tuner.lam' must be 0 with method vanilla"),
        (["--task", "hallway", "--method", "attention-tuner", "--set", "tuner.lam=0"],
         "config key 'tuner.lam' must be > 0 with method attention-tuner"),
        (["--task", "hallway", "--method", "vanilla", "--annotation-noise", "1"],
         "config key 'data.annotation_noise' is 1.0, but the run trains without the memory loss"),
        (["--task", "hallway", "--method", "attention-tuner", "--annotated-fraction", "0.5", "--set",
          "data.annotated_fraction=0.1"], "--set data.annotated_fraction: --annotated-fraction sets it too"),
        (["--resume", "/nonexistent/run"], "cannot resume"),
    ],
)
def test_cli_errors_exit_2_naming_the_problem(argv, message, capsys, tmp_path):
    assert main([*argv, "--run-dir", str(tmp_path / "r")] if "--resume" not in argv else argv) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "r" / "config.yaml").exists()


def test_help_has_examples():
    out = subprocess.run([sys.executable, "-m", "memory.fit", "--help"], cwd=REPO, capture_output=True, text=True)
    assert out.returncode == 0 and "examples:" in out.stdout and "--annotated-fraction" in out.stdout


def _metrics(run: Path) -> dict:
    return json.loads((run / "metrics.json").read_text())


def _comparable(m: dict) -> dict:
    return {k: m[k] for k in ("success_rate", "eval", "val_acc", "val_acc_memory", "val_loss_il", "val_loss_memory",
                              "global_steps", "epochs")}


@pytest.fixture(scope="module")
def uninterrupted(env, tmp_path_factory):
    run = tmp_path_factory.mktemp("runs") / "at"
    out = _fit(["--task", "hallway", "--method", "attention-tuner", "--preset", "smoke", "--run-dir", str(run),
                "--set", "train.epochs=4", *FAST], env)
    assert out.returncode == 0, out.stderr[-3000:]
    return run


@pytest.mark.parametrize("method", ["attention-tuner", "vanilla"])
def test_smoke_run_writes_every_output(method, env, uninterrupted, tmp_path):
    if method == "attention-tuner":
        run = uninterrupted
    else:
        run = tmp_path / "run"
        out = _fit(["--task", "hallway", "--method", method, "--preset", "smoke", "--run-dir", str(run), *FAST], env)
        assert out.returncode == 0, out.stderr[-3000:]
        # no terminal, no progress bar: a line an epoch, with that epoch's training and held-out numbers
        lines = [ln for ln in out.stderr.splitlines() if ln.startswith("[memory] epoch ")]
        assert [ln.split(":")[0] for ln in lines] == ["[memory] epoch 1/2", "[memory] epoch 2/2"], out.stderr[-3000:]
        assert all("loss " in ln and "val acc " in ln and "min in all" in ln for ln in lines)
    assert (run / "config.yaml").is_file() and (run / "checkpoints" / "last.ckpt").is_file()
    assert (run / "attention.png").stat().st_size > 1000
    assert (run / "curves.png").stat().st_size > 1000
    assert (run / "logs" / "csv" / "metrics.csv").is_file()
    logged = (run / "logs" / "csv" / "metrics.csv").read_text().splitlines()[0]
    for key in ("loss/il", "loss/memory", "train/acc", "val/acc"):
        assert key in logged
    m = _metrics(run)
    assert 0.0 <= m["success_rate"] <= 1.0 and m["eval"]["trials"] == 16 and 0.0 <= m["val_acc"] <= 1.0
    assert m["settings"]["method"] == method and m["settings"]["lam"] == (10.0 if method == "attention-tuner" else 0.0)


def test_kill_and_resume_gives_the_same_results(env, uninterrupted, tmp_path):
    run = tmp_path / "killed"
    args = ["--task", "hallway", "--method", "attention-tuner", "--preset", "smoke", "--run-dir", str(run),
            "--set", "train.epochs=4", *FAST]
    proc = subprocess.Popen([sys.executable, "-m", "memory.fit", *args], env=env, cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ckpt = run / "checkpoints" / "last.ckpt"
    deadline = time.time() + 240
    while not ckpt.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert ckpt.exists() and not (run / "metrics.json").exists(), "the run should have been killed mid-way"
    saved = torch.load(ckpt, map_location="cpu", weights_only=False)
    killed_at, killed_seconds = saved["epoch"], saved["callbacks"]["RunClock"]["seconds"]
    out = _fit(["--resume", str(run), "--set", "eval.workers=1"], env)  # where it runs may change on resume
    assert out.returncode == 0, out.stderr[-3000:]
    resumed, reference = _metrics(run), _metrics(uninterrupted)
    assert resumed["timing"]["resumed"] and killed_at < 3
    # the run's clock goes on across the kill: the killed process's seconds up to its checkpoint are counted
    assert resumed["timing"]["processes"] == 2 and reference["timing"]["processes"] == 1
    assert resumed["timing"]["total_seconds"] > killed_seconds + resumed["timing"]["eval_seconds"] > 0
    assert _comparable(resumed) == _comparable(reference)
    log = Path("logs") / "csv" / "metrics.csv"  # the rows the resume redid are kept once
    assert (run / log).read_text() == (uninterrupted / log).read_text()
    a = torch.load(ckpt, map_location="cpu", weights_only=False)["state_dict"]
    b = torch.load(uninterrupted / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)["state_dict"]
    assert all(torch.equal(a[k], b[k]) for k in b)


def test_cosine_schedule_anneals_the_lr_to_zero_by_the_last_step(env, uninterrupted, tmp_path):
    run = tmp_path / "cosine"
    out = _fit(["--task", "hallway", "--method", "vanilla", "--preset", "smoke", "--run-dir", str(run),
                "--set", "train.epochs=2", "--set", "train.lr_schedule=cosine", "--set", "eval.trials=0", *FAST], env)
    assert out.returncode == 0, out.stderr[-3000:]
    ckpt = torch.load(run / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    assert ckpt["lr_schedulers"][0]["last_epoch"] == ckpt["global_step"] > 0  # stepped once per optimiser step
    assert ckpt["optimizer_states"][0]["param_groups"][0]["lr"] == pytest.approx(0.0, abs=1e-12)
    constant = torch.load(uninterrupted / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    lr = yaml.safe_load((uninterrupted / "config.yaml").read_text())["train"]["lr"]
    assert constant["optimizer_states"][0]["param_groups"][0]["lr"] == lr and not constant["lr_schedulers"]


def test_precision_auto_is_resolved_once_and_kept_on_resume(monkeypatch):
    from configs import kernel

    monkeypatch.setattr(kernel, "native_bf16_cpu", lambda: True)
    cpu = {"trainer": {"accelerator": "cpu"}}
    cfg = build_config(task="mortar-mayhem", method="vanilla", preset="small", extra=cpu)
    assert cfg.trainer.precision == "bf16-mixed"  # the small preset says auto; the run folder records what it took
    monkeypatch.setattr(kernel, "native_bf16_cpu", lambda: False)  # resumed where bfloat16 is not native
    assert resume_config(to_dict(cfg), accelerator="cpu").trainer.precision == "bf16-mixed"
    again = build_config(task="mortar-mayhem", method="vanilla", preset="small", extra=cpu)
    assert again.trainer.precision == "32-true"
    with pytest.raises(ConfigError, match="trainer.precision.*bf17"):
        build_config(task="hallway", method="vanilla", preset="smoke", overrides=["trainer.precision=bf17"])


def test_bf16_mixed_precision_with_gradient_clipping_trains(env, tmp_path):
    # Lightning refuses to clip a fused optimiser's gradients under mixed precision; the module then uses foreach.
    run = tmp_path / "bf16"
    out = _fit(["--task", "hallway", "--method", "attention-tuner", "--preset", "smoke", "--run-dir", str(run),
                "--set", "train.epochs=2", "--set", "trainer.precision=bf16-mixed",
                "--set", "train.gradient_clip_val=1.0",
                "--set", "eval.trials=0", *FAST], env)
    assert out.returncode == 0, out.stderr[-3000:]
    ckpt = torch.load(run / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    group = ckpt["optimizer_states"][0]["param_groups"][0]
    assert ckpt["global_step"] > 0 and group["foreach"] and not group["fused"]
    assert math.isfinite(_metrics(run)["val_loss_il"])


def test_select_val_loss_evaluates_the_epoch_with_the_lowest_held_out_loss(env, tmp_path):
    run = tmp_path / "best"
    out = _fit(["--task", "hallway", "--method", "vanilla", "--preset", "smoke", "--run-dir", str(run),
                "--set", "train.epochs=5", "--set", "train.lr=3e-2", "--set", "train.select=val-loss",
                "--set", "eval.trials=4", *FAST], env)
    assert out.returncode == 0, out.stderr[-3000:]
    rows = [r for f in run.glob("logs/*/metrics.csv") for r in csv.DictReader(f.open()) if r.get("val/loss_il")]
    losses = {int(r["step"]): float(r["val/loss_il"]) for r in rows}
    assert len(losses) == 5
    best_step = min(losses, key=losses.get)
    m = _metrics(run)
    assert m["selected"]["by"] == "val-loss" and m["selected"]["step"] == best_step + 1  # logged at step - 1
    assert m["val_loss_il"] == pytest.approx(losses[best_step], rel=1e-4)  # the final numbers use those weights
    best = torch.load(run / "checkpoints" / "best.ckpt", map_location="cpu", weights_only=False)
    assert best["global_step"] == best_step + 1
    # lr 3e-2 makes the held-out loss rise again in the last epoch here, so the selected weights are not the last
    assert best_step + 1 < m["global_steps"] and m["val_loss_il"] != pytest.approx(losses[max(losses)], rel=1e-6)
    # the final weights (the thesis' protocol) are evaluated too, on the same trials
    assert m["final"]["step"] == m["global_steps"] and m["final"]["eval"]["trials"] == m["eval"]["trials"] == 4


def test_resume_refuses_other_settings(tmp_path, capsys):
    assert main(["--resume", str(tmp_path), "--seed", "3"]) == 2
    assert "--resume takes the config saved in the run folder" in capsys.readouterr().err


def test_resume_accepts_hardware_overrides_only():
    saved = to_dict(build_config(task="hallway", method="vanilla", preset="smoke"))
    cfg = resume_config(saved, ["trainer.threads=1", "eval.workers=3"], accelerator="cpu")
    assert (cfg.trainer.threads, cfg.eval.workers, cfg.trainer.accelerator) == (1, 3, "cpu")
    assert cfg.train.lr == saved["train"]["lr"] and cfg.model.d_model == saved["model"]["d_model"]
    with pytest.raises(UsageError, match="train.lr"):
        resume_config(saved, ["train.lr=1e-3"])
    # a run folder saved when the Trainer's keys were under train. resumes the same
    old = {k: v for k, v in saved.items() if k != "trainer"}
    old["train"] = {**saved["train"], **saved["trainer"], "threads": 2}
    assert "trainer" not in old and old["train"]["precision"] == "32-true"
    cfg = resume_config(old)
    assert (cfg.trainer.threads, cfg.trainer.precision, cfg.train.lr) == (2, "32-true", saved["train"]["lr"])


def test_rollouts_in_workers_match_in_process(tmp_path):
    from memory.module import build_policy
    from memory.rollout import eval_seeds, evaluate

    torch.manual_seed(0)
    spec = {"kind": "minigrid", "num_actions": 7, "d_model": 16, "n_layers": 1, "n_heads": 2, "d_ff": 32,
            "max_steps": 100}
    model = build_policy(spec)
    seeds = eval_seeds(3, 12)
    assert min(seeds) > 10**11  # disjoint from training seeds (dataset seed * 1e6 + i)
    kwargs = dict(task="hallway", env_kwargs={"length": 2}, seeds=seeds, wave=4)
    local = evaluate(spec, model.state_dict(), workers=0, model=model, **kwargs)
    remote = evaluate(spec, model.state_dict(), workers=2, **kwargs)
    assert local == remote and local["trials"] == 12


def test_curves_read_the_logged_values_and_plot_several_runs(uninterrupted, tmp_path, capsys):
    from memory.plots import main as plots_main
    from memory.plots import read_curves

    curves = read_curves(uninterrupted)
    steps = [s for s, _ in curves["loss/il_step"]]
    assert steps == sorted(steps) and len(steps) >= 4  # smoke logs every step
    rows = (uninterrupted / "logs" / "csv" / "metrics.csv").read_text().splitlines()
    header = rows[0].split(",")
    first = next(r.split(",") for r in rows[1:] if r.split(",")[header.index("loss/il_step")])
    assert curves["loss/il_step"][0] == (int(float(first[header.index("step")])),
                                          float(first[header.index("loss/il_step")]))
    assert all(0.0 <= v <= 1.0 for _, v in curves["val/acc"]) and curves["val/acc"]
    # one validation row per epoch (4): the final validation of metrics.json is not logged again
    val_rows = [r.split(",") for r in rows[1:] if r.split(",")[header.index("val/acc")]]
    assert len(val_rows) == 4, val_rows
    assert float(val_rows[-1][header.index("val/acc")]) == pytest.approx(_metrics(uninterrupted)["val_acc"])
    out = tmp_path / "both.png"
    assert plots_main([str(uninterrupted), str(uninterrupted), "--labels", "a,b", "--out", str(out)]) == 0
    assert out.stat().st_size > 1000
    assert plots_main([str(tmp_path / "nothing"), "--out", str(out)]) == 2
    assert "has no logs/csv/metrics.csv" in capsys.readouterr().err
    assert plots_main([str(uninterrupted), "--labels", "a,b"]) == 2
    assert plots_main([str(uninterrupted), str(uninterrupted), "--labels", "a,a", "--out", str(out)]) == 2
    assert plots_main([str(uninterrupted), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "the label 'a' names two runs" in err and f"--out {tmp_path} is a folder" in err
    assert plots_main([str(uninterrupted), "--out", str(tmp_path / "c.pdf")]) == 0  # the format its name says
    assert (tmp_path / "c.pdf").read_bytes().startswith(b"%PDF")
    assert plots_main([str(uninterrupted), "--out", str(tmp_path / "c.jpg")]) == 2
    assert f"--out {tmp_path / 'c.jpg'}: give a file name ending in .png, .pdf, .svg" in capsys.readouterr().err


def test_curves_of_a_run_without_pairs_keep_a_linear_memory_loss_axis(tmp_path, recwarn):
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from memory.plots import plot_curves

    run = tmp_path / "no-pairs"
    (run / "logs" / "csv").mkdir(parents=True)
    (run / "logs" / "csv" / "metrics.csv").write_text(
        "step,loss/il_step,loss/memory_step,val/acc\n0,1.5,0.0,\n1,1.2,0.0,\n1,,,0.6\n")
    captured = {}
    original = plt.Figure.savefig

    def keep(fig, *args, **kwargs):
        captured["scales"] = [ax.get_yscale() for ax in fig.axes]
        return original(fig, *args, **kwargs)

    plt.Figure.savefig = keep
    try:
        plot_curves({"vanilla": run}, tmp_path / "curves.png")
    finally:
        plt.Figure.savefig = original
    # success, imitation loss, memory loss, accuracy: the all-zero memory loss stays linear, the positive one is log
    assert captured["scales"] == ["linear", "log", "linear", "linear"]
    assert not [w for w in recwarn if "log-scaled" in str(w.message)]


def test_no_annotated_held_out_trajectory_logs_no_memory_loss(env, tmp_path):
    run = tmp_path / "run"
    out = _fit(["--task", "hallway", "--method", "attention-tuner", "--preset", "smoke", "--run-dir", str(run),
                "--annotated-fraction", "0", "--set", "eval.trials=2", *FAST], env)
    assert out.returncode == 0, out.stderr[-3000:]
    m = _metrics(run)
    assert m["settings"]["annotated_fraction_realised"] == 0.0
    assert m["val_loss_memory"] is None and m["val_loss_il"] > 0  # not measured, rather than a perfect 0


def test_memory_evaluate_sweeps_cache_budgets_over_a_finished_run_and_continues(uninterrupted, tmp_path, capsys):
    import shutil

    from memory.evaluate import main as evaluate_main

    run = tmp_path / "run"
    shutil.copytree(uninterrupted, run)
    metrics = json.loads((run / "metrics.json").read_text())
    covering = 2 * metrics["settings"]["model"]["max_steps"]
    argv = [str(run), "--tokens", f"4,{covering}", "--policies", "attention,recency", "--workers", "0"]
    assert evaluate_main(argv) == 0
    rows = json.loads((run / "cache_budget.json").read_text())["rows"]
    assert [(r["policy"], r["tokens"]) for r in rows] == [("full", None), ("attention", 4), ("attention", covering),
                                                          ("recency", 4), ("recency", covering)]
    # the full cache reproduces the run's own evaluation, and so does any budget that covers the episode
    assert rows[0]["success_rate"] == metrics["success_rate"] and rows[0]["trials"] == metrics["eval"]["trials"]
    assert rows[2]["success_rate"] == rows[4]["success_rate"] == metrics["success_rate"]
    ends = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("[memory] evaluating (")
            and ln.split(": ")[1].startswith(f"{rows[0]['trials']}/")]  # each row's progress, ended, in a log
    assert len(ends) == 5 and ", full cache)" in ends[0]
    assert evaluate_main(argv) == 0  # every row is there: nothing is evaluated again
    assert "success" not in capsys.readouterr().err
    assert json.loads((run / "cache_budget.json").read_text())["rows"] == rows
    assert evaluate_main([str(run), "--tokens", "4", "--policies", "recency", "--workers", "0"]) == 0
    shown = json.loads(capsys.readouterr().out)["rows"]  # what was asked for, the file keeping every row
    assert shown == [rows[0], rows[3]]
    # key: scored against recall queries from the run's training demonstrations; recency has no score, so its
    # rows are the ones there already
    argv_score = [str(run), "--tokens", f"4,{covering}", "--policies", "attention,recency", "--score", "relative,key",
                  "--workers", "0"]
    assert evaluate_main(argv_score) == 0
    shown = json.loads(capsys.readouterr().out)["rows"]  # another score is another row
    assert [(r["policy"], r["score"]) for r in shown[1:]] == [("attention", "relative")] * 2 + [
        ("attention", "key")] * 2 + [("recency", "max")] * 2
    assert shown[2]["success_rate"] == shown[4]["success_rate"] == metrics["success_rate"]  # covering caches
    assert shown[5:] == [rows[3], rows[4]]
    everything = json.loads((run / "cache_budget.json").read_text())["rows"]
    assert len(everything) == 9
    # --force evaluates what it is asked again and keeps the file's other rows
    assert evaluate_main([str(run), "--tokens", "4", "--policies", "recency", "--workers", "0", "--force"]) == 0
    again = json.loads((run / "cache_budget.json").read_text())["rows"]
    capsys.readouterr()

    def same(r):
        return json.dumps({k: v for k, v in r.items() if k != "seconds"}, sort_keys=True)

    assert len(again) == 9 and sorted(map(same, again)) == sorted(map(same, everything))
    assert again[-2:] != everything[-2:] and [same(r) for r in again[-2:]] == [same(everything[0]), same(everything[3])]
    rows = [r for r in again if r["score"] in (None, "max")]
    kept = (run / "cache_budget.json").read_text()  # damaged from outside: refused in one line naming the file
    for damaged, why in (("{", "not readable as memory.evaluate's results"), ("{}", "it has no 'rows'"),
                         ('{"rows": [{"policy": "full"}]}', "a row lacks one of tokens")):
        (run / "cache_budget.json").write_text(damaged)
        assert evaluate_main(argv) == 2
        err = capsys.readouterr().err
        assert f"{run / 'cache_budget.json'}: " in err and why in err and "--force" in err, err
    (run / "cache_budget.json").write_text(kept)
    (run / "metrics.json").write_text("{}")
    assert evaluate_main(argv) == 2 and "metrics.json: not a memory.fit metrics file" in capsys.readouterr().err


def test_a_run_evaluated_with_a_key_scored_cache_takes_recall_queries_of_the_weights_it_evaluates(env, tmp_path):
    """``eval.cache_score=key`` in a run's own config: both evaluations (the selected weights and the final ones)
    roll out with a budget whose recall queries come from those weights on the training demonstrations."""
    run = tmp_path / "key"
    out = _fit(["--task", "hallway", "--method", "attention-tuner", "--preset", "smoke", "--run-dir", str(run),
                "--set", "train.epochs=2", "--set", "train.select=val-loss", "--set", "eval.cache_tokens=6",
                "--set", "eval.cache_score=key", "--set", "eval.cache_window=2", *FAST], env)
    assert out.returncode == 0, out.stderr[-3000:]
    m = _metrics(run)
    assert 0 <= m["success_rate"] <= 1 and 0 <= m["final"]["success_rate"] <= 1
    assert "score 'key' needs" not in out.stderr


@pytest.mark.parametrize("argv, message", [
    (["--tokens", "1"], "integers >= 2"), (["--tokens", "8,x"], "got 'x'"), (["--policies", "lru"], "got 'lru'"),
    (["--trials", "0"], "--trials: expected an integer >= 1, got 0"), (["--tokens", "8,8"], "names 8 twice"),
    (["--policies", "attention,attention"], "names a policy twice"),
    (["--workers", "-2"], "--workers: expected an integer >= 0, got -2"),
    (["--score", "mean"], "--score takes max, sum, relative, key (comma-separated), got 'mean'"),
    (["--score", "key,key"], "names a score twice")])
def test_memory_evaluate_refuses_bad_arguments_naming_them(argv, message, tmp_path, capsys):
    from memory.evaluate import main as evaluate_main

    with pytest.raises(SystemExit) as exc:
        evaluate_main([str(tmp_path), *argv])
    assert exc.value.code == 2 and message in capsys.readouterr().err
    assert evaluate_main([str(tmp_path / "missing")]) == 2
    assert "memory.evaluate: error:" in capsys.readouterr().err


def test_print_config_shows_the_resolved_config_and_makes_no_run_folder(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["--task", "ordering", "--method", "vanilla", "--preset", "small", "--seed", "3",
                 "--set", "train.epochs=60", "--print-config"]) == 0
    shown = yaml.safe_load(capsys.readouterr().out)
    expected = to_dict(build_config(task="ordering", method="vanilla", preset="small", seed=3,
                                    overrides=["train.epochs=60"]))
    assert shown == expected and shown["train"]["epochs"] == 60 and shown["tuner"]["lam"] == 0.0
    assert list(tmp_path.iterdir()) == []
    assert main(["--task", "ordering", "--method", "vanilla", "--set", "train.lr=-1", "--print-config"]) == 2
    assert "train.lr" in capsys.readouterr().err  # the checks of a run come first
    assert main(["--resume", str(tmp_path), "--print-config"]) == 2
    assert "--print-config shows a new run's config" in capsys.readouterr().err


def test_resuming_a_finished_run_says_so_and_changes_nothing(uninterrupted, tmp_path, capsys):
    import shutil

    from memory.fit import main as fit_main

    run = tmp_path / "run"
    shutil.copytree(uninterrupted, run)
    def files():
        return {p.name: p.read_bytes() for p in run.rglob("*") if p.is_file() and p.name != "run.lock"}

    before = files()
    assert fit_main(["--resume", str(run)]) == 0
    assert f"{run} has finished; its metrics are in {run / 'metrics.json'}" in capsys.readouterr().err
    assert files() == before
