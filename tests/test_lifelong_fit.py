"""The front door end to end on real Meta-World pieces at smoke sizes: every output, kill -9 and resume, the CLI's
errors, the NaN guard, a Multitask run, and a 2-process DDP run (gloo)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from configs import UsageError
from lifelong.fit import main

TASKS = "hammer,push-wall"


@pytest.fixture(scope="session")
def demo_cache(tmp_path_factory) -> Path:
    """Demonstrations of the two smoke tasks, collected once for the whole session."""
    from envs.metaworld import collect_demonstrations

    root = tmp_path_factory.mktemp("demos")
    for task in TASKS.split(","):
        collect_demonstrations(task, n=3, max_steps=200, seed=0, cache_dir=root, progress=False)
    return root


def common(cache: Path, tmp: Path, *extra: str) -> list[str]:
    return ["--tasks", TASKS, "--preset", "smoke", "--accelerator", "cpu",
            "--set", f"data.cache_dir={cache}", "--set", f"eval.reference_dir={tmp / 'reference'}",
            "--set", "trainer.progress_bar=false", *extra]


def weights(run: Path) -> dict[str, torch.Tensor]:
    return torch.load(run / "checkpoints" / "last.ckpt", weights_only=False)["state_dict"]


def test_two_task_smoke_run_writes_every_output(demo_cache, tmp_path):
    run = tmp_path / "run"
    assert main(common(demo_cache, tmp_path, "--run-dir", str(run))) == 0
    for name in ("config.yaml", "metrics.json", "success_matrix.csv", "success_matrix.png",
                 "checkpoints/last.ckpt", "checkpoints/bucket-01.ckpt", "checkpoints/bucket-02.ckpt",
                 "logs/csv/metrics.csv", "timing.json"):
        assert (run / name).is_file(), name
    timing = json.loads((run / "timing.json").read_text())
    assert len(timing["seconds_per_row"]) == 3 and all(t > 0 for t in timing["seconds_per_row"])
    assert timing["total_seconds"] == pytest.approx(sum(timing["seconds_per_row"])) and timing["processes"] == 1
    m = json.loads((run / "metrics.json").read_text())
    assert m["num_buckets"] == 2 and len(m["success_matrix"]) == 3
    assert {"average_success", "forgetting", "forward_transfer_fixed_ref_0.5"} <= set(m)
    assert "forward_transfer" not in m and m["forward_transfer_reference"].startswith("missing")
    assert "loss/bc" in (run / "logs" / "csv" / "metrics.csv").read_text().splitlines()[0]


def test_kill_and_resume_ends_with_the_same_metrics(demo_cache, tmp_path):
    args = common(demo_cache, tmp_path, "--set", "train.epochs_per_bucket=25")
    ref = tmp_path / "ref"
    assert main([*args, "--run-dir", str(ref)]) == 0

    cut = tmp_path / "cut"
    proc = subprocess.Popen([sys.executable, "-m", "lifelong.fit", *args, "--run-dir", str(cut)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 300
        while not (cut / "checkpoints" / "bucket-01.ckpt").exists():
            assert proc.poll() is None, "the run ended before its first bucket checkpoint"
            assert time.time() < deadline
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    assert not (cut / "metrics.json").exists(), "the kill came too late to test anything"
    assert main(["--resume", str(cut), "--set", "eval.workers=1"]) == 0  # where it runs may change on resume
    a, b = json.loads((ref / "metrics.json").read_text()), json.loads((cut / "metrics.json").read_text())
    assert a == b
    log = Path("logs") / "csv" / "metrics.csv"  # the rows the resume redid are kept once
    assert (cut / log).read_text() == (ref / log).read_text()
    timing = json.loads((cut / "timing.json").read_text())  # the clock goes on across the kill
    assert timing["processes"] == 2 and all(t > 0 for t in timing["seconds_per_row"])
    wa, wb = weights(ref), weights(cut)
    assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)


@pytest.mark.parametrize("flags, accepted", [
    (["--strategy", "nope"], "accepted: finetune, multitask"),
    (["--benchmark", "cw11"], "accepted: cw10, cw20, bb10"),
    (["--preset", "huge"], "accepted: smoke, small, paper"),
    (["--tasks", "hammer,not-a-task"], "hammer-v3"),
    (["--set", "train.lrr=1"], "train.lrr"),
    (["--set", "train.batch_size=big"], "train.batch_size"),
    (["--strategy", "finetune,multitask"], "'finetune' and 'multitask' cannot be composed"),
    # what names a run is its flags' (a config.yaml would name what did not run), and a key is given once
    (["--set", "benchmark=cw11"], "--set benchmark: the run's benchmark is --benchmark"),
    (["--set", "tasks=[foo]"], "--set tasks: a custom stream's tasks are --tasks"),
    (["--preset", "smoke", "--set", "preset=paper"], "--set preset: the run's size preset is --preset"),
    (["--strategy", "tdgr", "--set", "strategies=[ewc]"], "--set strategies: the run's strategies are --strategy"),
    (["--seed", "3", "--set", "seed=5"], "--set seed: the run's seed is --seed"),
    (["--set", "strategy_overrides.tdgr.train.epochs_per_bucket=1"], "merged before --set, so this would change"),
    (["--strategy", "tdgr", "--replay-ratio", "0.7", "--set", "strategy_options.tdgr.replay_ratio=0.5"],
     "--set strategy_options.tdgr.replay_ratio: --replay-ratio sets it too"),
    (["--accelerator", "cpu", "--set", "trainer.accelerator=gpu"], "--set trainer.accelerator: --accelerator sets"),
    (["--strategy", "tdgr", "--set", "strategy_options.ewc.lam=3"],
     "'strategy_options.ewc.lam': ewc is not a strategy of this run; its strategies: tdgr"),
    # comma lists: an empty item is a typo, not a default
    (["--seed", "1,,2"], "--seed '1,,2' has an empty item"),
    (["--strategy", "tdgr,"], "--strategy 'tdgr,' has an empty item"),
    (["--strategy", ""], "--strategy '' has an empty item"),
    (["--tasks", "hammer,,push-wall"], "--tasks 'hammer,,push-wall' has an empty item"),
    (["--benchmark", "foo", "--tasks", "hammer"], "--benchmark foo and --tasks hammer both name the stream"),
])
def test_cli_errors_exit_2_and_name_what_is_accepted(flags, accepted, capsys, tmp_path):
    assert main([*flags, "--run-dir", str(tmp_path / "never")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lifelong.fit: error: ") and accepted in err


def test_resume_refuses_a_set_that_changes_what_the_run_computes(demo_cache, tmp_path, capsys):
    run = tmp_path / "r"
    run.mkdir()
    (run / "config.yaml").write_text("seed: 1\n")
    assert main(["--resume", str(run), "--set", "train.lr=1e-2"]) == 2
    err = capsys.readouterr().err
    assert "--set train.lr would change what it computes" in err and "trainer.threads" in err


def test_nan_loss_stops_with_bucket_and_step(demo_cache, tmp_path, capsys):
    assert main(common(demo_cache, tmp_path, "--set", "train.lr=.inf", "--run-dir", str(tmp_path / "r"))) == 1
    err = capsys.readouterr().err
    assert "bucket 1/2 (hammer-v3)" in err and "global step" in err


def test_multitask_smoke_is_one_bucket(demo_cache, tmp_path):
    run = tmp_path / "mt"
    assert main(common(demo_cache, tmp_path, "--strategy", "multitask", "--run-dir", str(run))) == 0
    m = json.loads((run / "metrics.json").read_text())
    assert m["num_buckets"] == 1 and "forgetting" not in m and m["strategies"] == ["multitask"]


def test_ddp_two_processes_complete_a_smoke_stream(demo_cache, tmp_path):
    run = tmp_path / "ddp"
    env = {k: v for k, v in os.environ.items() if k not in ("LOCAL_RANK", "LONGHORIZON_RUN_DIR")}
    out = subprocess.run([sys.executable, "-m", "lifelong.fit", *common(demo_cache, tmp_path, "--devices", "2"),
                          "--run-dir", str(run)], env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    m = json.loads((run / "metrics.json").read_text())
    assert m["num_buckets"] == 2 and len(m["success_matrix"]) == 3


def test_multi_seed_resume_takes_seeds_in_numeric_order(tmp_path):
    from lifelong.run import natural_key

    names = ["seed-10", "seed-2", "seed-1", "seed-3"]
    assert [p.name for p in sorted((tmp_path / n for n in names), key=natural_key)] == [
        "seed-1", "seed-2", "seed-3", "seed-10"]


def test_report_groups_seeds_and_fills_forward_transfer_from_references_cached_later(demo_cache, tmp_path, capsys):
    from configs import RunFolder, from_dict
    from lifelong.config import LifelongConfig
    from lifelong.metrics import mean_ci90
    from lifelong.report import main as report_main
    from lifelong.report import report
    from lifelong.run import reference_path

    parent, other = tmp_path / "seeds", tmp_path / "other"
    assert main(common(demo_cache, tmp_path, "--seed", "1,2", "--run-dir", str(parent))) == 0
    assert main(common(demo_cache, tmp_path, "--seed", "3", "--set", "train.lr=3e-3", "--run-dir", str(other))) == 0
    runs = [json.loads((parent / f"seed-{s}" / "metrics.json").read_text()) for s in (1, 2)]
    assert all(m["forward_transfer_reference"].startswith("missing") for m in runs)
    agg = json.loads((parent / "aggregate.json").read_text())
    assert agg["seeds"] == [1, 2] and agg["metrics"]["average_success"]["mean"] == pytest.approx(
        sum(m["average_success"] for m in runs) / 2)

    groups, text = report([parent, other], out=tmp_path / "rep")
    assert [[r.config.seed for r in g.runs] for g in groups] == [[1, 2], [3]]  # lr differs: another method
    assert groups[0].label != groups[1].label and groups[0].label.startswith("finetune [")
    s = groups[0].summary()
    assert s["average_success"] == mean_ci90([m["average_success"] for m in runs])
    assert s["forward_transfer"] is None and "python -m lifelong.reference" in text
    assert "no reference row to test the rows against" in text and "(ref)" not in text  # runs no table names
    assert "differs from what the table's command builds" not in text  # no table's command to differ from
    for name in ("report.md", "report.json", "report.png"):
        assert (tmp_path / "rep" / name).is_file(), name

    def strict(constant):
        raise AssertionError(f"report.json holds {constant}, which standard JSON has not")

    one_seed = json.loads((tmp_path / "rep" / "report.json").read_text(), parse_constant=strict)["groups"][1]
    assert one_seed["average_success"]["n"] == 1 and one_seed["average_success"]["ci90"] is None
    import shutil

    shutil.copytree(parent / "seed-1", tmp_path / "copy")  # one seed twice would count as two seeds
    with pytest.raises(UsageError, match=r"'.*seed-1' and '.*copy' are the same run \(same config, seed 1\)"):
        report([parent, tmp_path / "copy"])
    (tmp_path / "copy" / "metrics.json").unlink()  # unfinished, under a folder given whole: left out, and said
    shutil.copytree(parent, tmp_path / "all" / "seeds")
    shutil.move(tmp_path / "copy", tmp_path / "all" / "killed")
    assert report_main([str(tmp_path / "all")]) == 0
    assert "left out 1 unfinished run(s) under" in capsys.readouterr().err
    memory_run = tmp_path / "memory-run"  # the other chapter's folder, named directly
    memory_run.mkdir()
    (memory_run / "config.yaml").write_text("task: hallway\nmethod: vanilla\nseed: 1\n")
    (memory_run / "metrics.json").write_text("{}")
    assert report_main([str(memory_run)]) == 2
    assert "is a memory.fit run folder" in capsys.readouterr().err

    # References written after the runs ended, into another folder (success 0.5 on both tasks): the report now
    # computes forward transfer, which must equal the runs' own forward_transfer_fixed_ref_0.5.
    later = tmp_path / "references-later"
    for seed in (1, 2):
        cfg = from_dict(LifelongConfig, RunFolder.open(parent / f"seed-{seed}").load_config())
        cfg.eval.reference_dir = str(later)
        for task in cfg.tasks:
            path = reference_path(cfg, task, len(cfg.tasks))
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps({"success": 0.5}))
    assert report([parent])[0][0].summary()["forward_transfer"] is None  # not where the runs look
    groups, _ = report([parent], reference_dir=later)
    got = [r.metrics["forward_transfer"] for r in groups[0].runs]
    assert got == pytest.approx([m["forward_transfer_fixed_ref_0.5"] for m in runs])

    assert report_main([str(tmp_path / "nowhere")]) == 2
    assert "lifelong.report: error: no such run folder" in capsys.readouterr().err
    (tmp_path / "a-file").write_text("")
    assert report_main([str(parent), "--out", str(tmp_path / "a-file" / "report")]) == 2
    assert "cannot make the report folder" in capsys.readouterr().err
    (parent / "seed-1" / "metrics.json").write_text("{not json")
    assert report_main([str(parent / "seed-1")]) == 2
    assert "unreadable metrics" in capsys.readouterr().err


def test_reference_command_caches_both_tasks_and_a_later_run_reports_forward_transfer(demo_cache, tmp_path, capsys):
    from lifelong.reference import main as reference_main

    refs = tmp_path / "reference"
    args = ["--tasks", TASKS, "--preset", "smoke", "--seed", "1", "--set", f"data.cache_dir={demo_cache}",
            "--set", f"eval.reference_dir={refs}", "--set", "trainer.progress_bar=false"]
    assert reference_main([*args, "--run-root", str(tmp_path / "reference-runs")]) == 0
    cached = sorted(refs.glob("*.json"))
    assert [json.loads(p.read_text())["task"] for p in cached] == ["hammer-v3", "push-wall-v3"]
    assert reference_main([*args, "--run-root", str(tmp_path / "reference-runs")]) == 0  # cached: nothing retrained
    assert capsys.readouterr().out.count("cached at") == 2
    run = tmp_path / "run"
    assert main(common(demo_cache, tmp_path, "--seed", "1", "--run-dir", str(run))) == 0
    m = json.loads((run / "metrics.json").read_text())
    success = sorted(json.loads(p.read_text())["success"] for p in cached)
    assert isinstance(m["forward_transfer"], float) and sorted(m["forward_transfer_reference"].values()) == success


def test_print_config_shows_each_runs_config_and_makes_no_run_folder(tmp_path, capsys, monkeypatch):
    import yaml

    from configs import to_dict
    from lifelong.run import config_from_options

    monkeypatch.chdir(tmp_path)
    assert main(["--strategy", "tdgr,ewc", "--preset", "small", "--seed", "1,2", "--ewc-lambda", "7",
                 "--set", "train.lr=3e-4", "--print-config"]) == 0
    out = capsys.readouterr().out
    docs = list(yaml.safe_load_all(out))
    assert [line for line in out.splitlines() if line.startswith("#")] == ["# seed-1", "# seed-2"]
    for seed, shown in zip((1, 2), docs):
        expected = config_from_options(strategy="tdgr,ewc", preset="small", seed=seed, overrides=["train.lr=3e-4"],
                                       ewc_lambda=7.0)
        assert shown == to_dict(expected) and shown["strategy_options"]["ewc"]["lam"] == 7.0
    assert list(tmp_path.iterdir()) == []
    assert main(["--strategy", "tdgr", "--set", "strategy_options.tdgr.replay_lenght=global", "--print-config"]) == 2
    assert "replay_lenght" in capsys.readouterr().err  # the checks of a run come first


@pytest.mark.parametrize("strategy, generator", [("tdgr", "diffusion"), ("dgr", "gan"), ("cril", "diffusion")])
def test_a_run_config_writes_out_every_generator_setting_and_builds_the_same_strategy(strategy, generator):
    from configs import from_dict, to_dict
    from lifelong.config import LifelongConfig, load_config
    from lifelong.run import build_strategies, config_from_options, with_resolved_options

    cfg = config_from_options(strategy=strategy, preset="paper", generator=generator)
    shown = cfg.strategy_options[strategy]["generator_config"]  # the thesis' settings, code defaults included
    assert (shown["steps_per_task"], shown["warmup_steps"], shown["diffusion_steps"]) == (10_000, 50_000, 1000)
    assert shown["backbone"] == generator and shown["timestep_conditioned"] == (strategy == "tdgr")
    if strategy == "cril":
        assert cfg.strategy_options["cril"]["dynamics"]["hidden"] == 512
    saved = from_dict(LifelongConfig, to_dict(cfg))  # what --resume builds from config.yaml
    plain = load_config(preset="paper", strategies=[strategy],
                        layers=[{"strategy_options": {strategy: {"generator": generator}}}])
    (again,), (before,) = build_strategies([strategy], saved.strategy_options), build_strategies(
        [strategy], plain.strategy_options)
    assert again.generator_cfg == before.generator_cfg
    # a config saved before the settings were written out reads as one saved after (lifelong.report groups them)
    assert with_resolved_options(plain).strategy_options == cfg.strategy_options
