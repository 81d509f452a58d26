"""The experiments harness: tables as data, runs on Ray (embedded and a real two-node cluster), stop and go on,
failed runs, and the report of the committed CW10 records."""

from __future__ import annotations

import dataclasses
import importlib
import io
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from configs import UsageError
from experiments.__main__ import main
from experiments.state import state_of
from experiments.table import load_table, parse_only, table_names

REPO = Path(__file__).resolve().parents[1]
RECORDS = REPO / "docs" / "results"

TWO_TASK_TABLE = """
table: two-task
chapter: lifelong
title: two smoke tasks
axes:
  strategy: [finetune, tdgr]
  tasks: ["hammer,push-wall"]
metrics: [average_success, forgetting]
reference: {strategy: tdgr}
seeds: {smoke: [1, 2]}
set: ["trainer.progress_bar=false"]
"""


def _env(cache: Path) -> dict[str, str]:
    return {**os.environ, "LONGHORIZON_CACHE": str(cache), "RAY_USAGE_STATS_ENABLED": "0",
            "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}


def _harness(*args: str, cache: Path, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "experiments", *args], cwd=REPO, env=_env(cache),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **kw)


def _rows(report: Path) -> dict[str, dict]:
    data = json.loads((report / "report.json").read_text())
    return {r["label"]: {m: s["values"] for m, s in r["metrics"].items()} for r in data["rows"]}


# ----------------------------------------------------------------------------------------------- tables as data
def test_every_table_loads_and_names_runs_like_the_committed_records():
    for name in ("cw10", "bb10", "cw20", "replay-ratio", "ltmb", "memory-gym", "annotation-fraction",
                 "annotation-noise", "placement"):
        table = load_table(name)
        for preset in ("smoke", "small", "paper"):
            assert table.runs(preset), (name, preset)
    ids = {s.run_id for s in load_table("cw10").runs("small")}
    assert {"tdgr-cw10-small-1", "dgr-cw10-small-3", "finetune-cw10-small-2", "tdgr-gan-cw10-small-1"} <= ids
    # a non-generative strategy does not multiply by the generator axis: 4 x 3 + 3 x 2 x 3
    assert len(ids) == 4 * 3 + 3 * 2 * 3
    ratio = {s.run_id: s for s in load_table("replay-ratio").runs("small")}
    assert "tdgr-cw10-small-1" in ratio  # r = 0.9 is the default: the very runs of the cw10 table
    spec = ratio["dgr-cw10-small-replay_ratio=0.5-2"]
    assert spec.arguments[:2] == ("--strategy", "dgr") and ("--replay-ratio", "0.5") == spec.arguments[4:6]
    assert spec.variant == {"replay_ratio": 0.5}
    mem = {s.run_id: s for s in load_table("placement").runs("small")}
    heads = mem["hallway-small-attention-tuner-layers=last-heads=all-3"]  # a labelled value: named, and set as -1
    assert "tuner.layers=[-1]" in heads.arguments and "tuner.heads=all" in heads.arguments
    assert not any("tuner.layers" in a for a in mem["hallway-small-attention-tuner-heads=all-3"].arguments)
    assert load_table("memory-gym").runs("small")[0].run_id == "mortar-mayhem-small-vanilla-1"


def test_tables_sharing_a_run_quote_the_same_thesis_number_for_it():
    quoted: dict[tuple[str, str], tuple[str, list[float]]] = {}
    for name in table_names():
        table = load_table(name)
        for spec in table.runs("small"):
            for metric in table.metrics:
                value = table.thesis_value(spec.axes, metric)
                key = (spec.run_id.rsplit("-", 1)[0], metric)
                if value is not None and key in quoted:
                    assert quoted[key][1] == value, (key, quoted[key][0], name)
                elif value is not None:
                    quoted[key] = (name, value)
    assert quoted[("tdgr-bb10-small", "average_success")] == ("bb10", [81.7, 4.0])


@pytest.mark.parametrize("command", ["list", "run", "status", "report", "record", "plan"])
def test_every_subcommand_help_has_examples(command, capsys):
    with pytest.raises(SystemExit) as exit_:
        main([command, "--help"])
    out = capsys.readouterr().out
    assert exit_.value.code == 0 and "examples:" in out and f"python -m experiments {command}" in out


def test_thesis_values_and_reference_rows():
    cw10 = load_table("cw10")
    assert cw10.thesis_value({"strategy": "tdgr", "generator": "diffusion", "benchmark": "cw10"},
                             "average_success") == [81.9, 3.3]
    assert cw10.thesis_value({"strategy": "tdgr", "generator": "gan", "benchmark": "cw10"},
                             "forgetting") == [79.8, 4.2]
    assert cw10.thesis_value({"strategy": "multitask", "generator": "diffusion"}, "forgetting") is None
    ratio = load_table("replay-ratio")
    assert ratio.thesis_value({"strategy": "dgr", "replay_ratio": 0.7}, "average_success") == [62.5, 3.6]
    assert ratio.reference_axes({"strategy": "dgr", "benchmark": "cw10", "replay_ratio": 0.7}) == {
        "strategy": "tdgr", "benchmark": "cw10", "replay_ratio": 0.7}


def test_bad_input_is_named_with_what_is_accepted(capsys, tmp_path):
    with pytest.raises(UsageError, match="accepted: .*cw10"):
        load_table("cw11")
    with pytest.raises(UsageError, match="no axis 'strat'"):
        load_table("cw10").runs("small", only=parse_only(["strat=tdgr"]))
    with pytest.raises(UsageError, match="tdgrr.*accepted: .*tdgr"):
        load_table("cw10").runs("small", only=parse_only(["strategy=tdgrr"]))
    gan = load_table("cw10").runs("small", only=parse_only(["generator=gan"]))
    assert {s.method for s in gan} == {"dgr", "cril", "tdgr"}  # a non-generative strategy has no GAN run
    assert len(load_table("replay-ratio").runs("small", only=parse_only(["replay_ratio=0.50", "seed=1"]))) == 2
    with pytest.raises(UsageError, match="KEY=VALUE"):
        parse_only(["strategy"])
    assert main(["run", "cw10", "--preset", "tiny", "--dry-run"]) == 2
    assert "tiny" in capsys.readouterr().err
    assert main(["run", "cw10", "--seeds", "1,x", "--dry-run"]) == 2
    assert "1,x" in capsys.readouterr().err
    assert main(["run", "ltmb", "--seeds", "1,-1", "--dry-run"]) == 2
    assert "--seeds '1,-1': seeds are integers in [0, 4294967295]" in capsys.readouterr().err
    with pytest.raises(UsageError, match=r"--only seed=9: not a seed of table 'cw10' at small \(its seeds: 1, 2, 3"):
        load_table("cw10").runs("small", only=parse_only(["seed=9"]))
    with pytest.raises(UsageError, match="selects no run of table 'cw10'"):  # finetune has no GAN run
        load_table("cw10").runs("small", only=parse_only(["strategy=finetune", "generator=gan"]))
    assert main(["status", "cw10", "--records", str(tmp_path / "reslts")]) == 2  # a misspelt records folder
    assert "no such folder (give the records' folder, or 'none'" in capsys.readouterr().err
    assert main(["run", "cw10", "--cpus-per-run", "0", "--dry-run"]) == 2  # refused before a dry run prints
    assert "--cpus-per-run 0: must be at least 1" in capsys.readouterr().err
    assert main(["run", "cw10", "--parallel", "0", "--dry-run"]) == 2
    assert "--parallel 0" in capsys.readouterr().err
    blocked = tmp_path / "a-file"  # a report folder that cannot be made fails before any run starts
    blocked.write_text("")
    assert main(["run", "cw10", "--only", "strategy=finetune", "--run-root", str(tmp_path / "runs"),
                 "--out", str(blocked / "report")]) == 2
    assert "cannot make the report folder" in capsys.readouterr().err and not (tmp_path / "runs").exists()
    assert main(["record", "cw10", "--run-root", str(tmp_path / "nowhere"), "--records", str(tmp_path)]) == 2
    assert "no such folder" in capsys.readouterr().err


def test_runs_begun_before_go_on_first_then_the_rest_in_table_order(tmp_path):
    from experiments.runner import run_order

    specs = load_table("ltmb").runs("small", only=parse_only(["task=counting"]))
    states = {s.run_id: state_of(s, tmp_path, None) for s in specs}  # nothing here: all not started
    assert [s.run_id for s in run_order(specs, states)] == [s.run_id for s in specs]
    for spec, state in zip(specs, ("done", "not started", "not started", "stopped", "running", "trained")):
        states[spec.run_id] = dataclasses.replace(states[spec.run_id], state=state)
    assert [s.run_id for s in run_order(specs, states)] == [specs[i].run_id for i in (3, 5, 1, 2)]


def test_time_left_is_estimated_from_finished_runs_of_the_same_row_else_the_same_method_else_kind(tmp_path):
    from experiments.runner import estimate_remaining

    specs = {(s.axes["task"], s.method, s.seed): s for s in load_table("ltmb").runs("small")}
    st = {k: state_of(s, tmp_path, None) for k, s in specs.items()}  # all not started
    assert estimate_remaining(list(st.values()), 1) is None  # nothing finished: unknown
    for key, seconds in ((("hallway", "vanilla", 1), 100.0), (("counting", "vanilla", 1), 1000.0)):
        st[key] = dataclasses.replace(st[key], state="done", seconds=seconds)
    left = [st[("hallway", "vanilla", 2)], st[("counting", "vanilla", 2)], st[("ordering", "vanilla", 2)]]
    assert estimate_remaining([*left, st[("hallway", "vanilla", 1)], st[("counting", "vanilla", 1)]], 1) \
        == pytest.approx(100 + 1000 + 550)  # its own row, its own row, the method's mean
    assert estimate_remaining([*left, st[("hallway", "vanilla", 1)], st[("counting", "vanilla", 1)]], 2) \
        == pytest.approx(1650 / 2)
    cw10 = {(s.method, s.axes["generator"], s.seed): state_of(s, tmp_path, None)
            for s in load_table("cw10").runs("small")}
    done = [dataclasses.replace(cw10[("tdgr", "diffusion", 1)], state="done", seconds=6000.0),
            dataclasses.replace(cw10[("finetune", "diffusion", 1)], state="done", seconds=1000.0)]
    # CRIL has no finished run: a generative method's mean, not the table's (3,500 s)
    assert estimate_remaining([*done, cw10[("cril", "diffusion", 1)]], 1) == pytest.approx(6000)
    assert estimate_remaining([*done, cw10[("ewc", "diffusion", 1)]], 1) == pytest.approx(1000)



def test_a_begun_run_with_no_finished_peer_is_estimated_from_its_own_buckets(tmp_path):
    from experiments.runner import estimate_remaining
    from experiments.state import run_dir

    specs = {(s.method, s.seed): s for s in load_table("cw10").runs("small", only=parse_only(
        ["strategy=finetune,tdgr", "generator=diffusion"]))}
    st = {k: state_of(s, tmp_path, None) for k, s in specs.items()}
    folder = run_dir(tmp_path, specs[("tdgr", 1)])
    folder.mkdir(parents=True)
    rows = ["before training"] + [f"after bucket {b}" for b in range(1, 11)]
    at = [100.0, 300.0, 500.0] + [None] * 8  # two of ten buckets done, 200 s each
    (folder / "timing.json").write_text(json.dumps({"rows": rows, "seconds_at_row": at}))
    st[("tdgr", 1)] = dataclasses.replace(st[("tdgr", 1)], state="running", seconds=500.0, folder=folder)
    st[("finetune", 1)] = dataclasses.replace(st[("finetune", 1)], state="done", seconds=1000.0)
    begun = [st[("finetune", 1)], st[("tdgr", 1)], st[("tdgr", 2)]]
    assert estimate_remaining(begun, 1) == pytest.approx(8 * 200 + 1000)  # its own pace; the other, all runs' mean
    assert estimate_remaining([st[("tdgr", 1)]], 1) == pytest.approx(1600)  # nothing finished, its own pace known
    assert estimate_remaining([st[("tdgr", 1)], st[("tdgr", 2)]], 1) is None  # the other's still unknown
    st[("tdgr", 3)] = dataclasses.replace(st[("tdgr", 3)], state="done", seconds=3000.0)
    assert estimate_remaining([*begun, st[("tdgr", 3)]], 1) == pytest.approx(2500 + 3000)  # a finished peer first


def test_a_plan_runs_its_steps_in_turn_and_refuses_a_bad_step_before_any(capsys, tmp_path):
    plan = tmp_path / "plan.yaml"
    plan.write_text("preset: small\nsteps:\n  - {table: cw10, seeds: [2], only: {strategy: [packnet, finetune]}}\n"
                    "  - {table: ltmb, seeds: 3, only: {task: ordering, method: vanilla}}\n")
    assert main(["plan", str(plan), "--run-root", str(tmp_path / "runs"), "--records", "none", "--dry-run"]) == 0
    captured = capsys.readouterr()
    commands = [ln for ln in captured.out.splitlines() if ln.startswith("python -m")]
    assert [c.split()[3:7] for c in commands] == [["--strategy", "finetune", "--benchmark", "cw10"],
                                                  ["--strategy", "packnet", "--benchmark", "cw10"],
                                                  ["--task", "ordering", "--method", "vanilla"]]
    assert "--seed 2 " in commands[0] and "--seed 3 " in commands[2] and "--preset small" in commands[2]
    assert "plan step 2/2: run ltmb --preset small --seeds 3 --only task=ordering --only method=vanilla" in captured.err
    stopped = tmp_path / "runs" / "lifelong" / "packnet-cw10-small-2"  # --status: each step's counts, runs nothing
    stopped.mkdir(parents=True)
    (stopped / "config.yaml").write_text("seed: 2\n")
    assert main(["plan", str(plan), "--run-root", str(tmp_path / "runs"), "--records", "none", "--status"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("step 1/2 (cw10 --preset small --seeds 2 --only strategy=packnet,finetune): "
                               "1 stopped, 1 not started;")
    assert lines[1].startswith("step 2/2 (ltmb") and "1 not started" in lines[1]
    assert lines[2].startswith("plan (3 runs; one that steps share counted once, by the step with more left): "
                               "1 stopped, 2 not started;")
    plan.write_text("preset: small\nsteps:\n  - {table: cw10, seeds: [2]}\n  - {table: ltmb, only: {task: hall}}\n")
    assert main(["plan", str(plan), "--run-root", str(tmp_path / "runs"), "--dry-run"]) == 2
    err = capsys.readouterr()
    assert "step 2: --only task=hall: not a value of table 'ltmb'" in err.err and "python -m" not in err.out
    plan.write_text("steps:\n  - {table: ltmb, seed: 1}\n")
    assert main(["plan", str(plan), "--dry-run"]) == 2
    assert "step 1" in capsys.readouterr().err
    from experiments.__main__ import plan_steps

    committed = sorted((REPO / "configs" / "experiments" / "plans").glob("*.yaml"))
    assert committed and all(plan_steps(p) for p in committed)  # the committed plans name real tables and axes


def test_dry_run_prints_every_command_and_skips_committed_records(capsys, tmp_path):
    records = tmp_path / "records"  # Finetune's committed records only, whatever else gets recorded later
    for s in (1, 2, 3):
        shutil.copytree(REPO / "docs" / "results" / "lifelong" / f"finetune-cw10-small-{s}",
                        records / "lifelong" / f"finetune-cw10-small-{s}")
    assert main(["run", "cw10", "--preset", "small", "--only", "strategy=finetune,packnet", "--run-root",
                 str(tmp_path), "--records", str(records), "--dry-run"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [ln for ln in out if ln.startswith("# finetune-cw10-small-")] == [
        f"# finetune-cw10-small-{s}: done, skipped" for s in (1, 2, 3)]
    packnet = [ln for ln in out if "--strategy packnet" in ln]
    assert len(packnet) == 3 and all("--set trainer.threads=1" in ln and "--preset small" in ln for ln in packnet)
    assert f"--run-dir {tmp_path}/lifelong/packnet-cw10-small-2" in packnet[1]
    # a stopped run (a config.yaml, no metrics) is resumed, from its previous resume point if asked
    stopped = tmp_path / "lifelong" / "packnet-cw10-small-3"
    stopped.mkdir(parents=True)
    (stopped / "config.yaml").write_text("seed: 3\n")
    assert main(["run", "cw10", "--preset", "small", "--only", "strategy=packnet", "--only", "seed=3", "--run-root",
                 str(tmp_path), "--records", str(records), "--dry-run", "--from-previous"]) == 0
    assert capsys.readouterr().out.strip() == (f"python -m lifelong.fit --resume {stopped} --from-previous "
                                               "--accelerator cpu --set trainer.threads=1")


# ------------------------------------------------------------------------------------------------------ report
def test_report_of_a_table_with_nothing_done_is_refused_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "report"
    assert main(["report", "cw20", "--preset", "paper", "--out", str(out), "--run-root", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err
    assert "none of its" in err and "has results" in err
    assert "cw20 --preset paper" in err and "experiments run cw20" in err
    assert not out.exists()


def test_report_regenerates_the_cw10_small_table_from_the_committed_records(tmp_path, capsys):
    assert main(["report", "cw10", "--preset", "small", "--out", str(tmp_path), "--only",
                 "strategy=finetune,dgr,tdgr", "--only", "generator=diffusion",
                 "--run-root", str(tmp_path / "none")]) == 0
    text = capsys.readouterr().out
    data = json.loads((tmp_path / "report.json").read_text())
    rows = {(r["method"], r["generator"]): r for r in data["rows"]}
    tdgr = rows[("tdgr", "diffusion")]["metrics"]["average_success"]
    assert tdgr["n"] == 3 and tdgr["mean"] == pytest.approx((0.7467 + 0.6 + 0.6833) / 3, abs=1e-3)
    assert tdgr["thesis"] == {"mean": pytest.approx(0.819), "ci90": pytest.approx(0.033)}
    assert tdgr["p_vs_reference"] is None  # the reference row itself
    dgr = rows[("dgr", "diffusion")]["metrics"]["average_success"]
    assert 0 < dgr["p_vs_reference"] < 1 and set(dgr["values"]) == {"1", "2", "3"}
    ft = rows[("finetune", None)]["metrics"]["forward_transfer"]
    assert ft["n"] == 3  # filled in from the committed single-task references
    assert "| t-DGR (diffusion) (ref) | 67.7 ± 12.4 | 81.9 ± 3.3 |" in text
    assert (tmp_path / "report.png").stat().st_size > 10_000
    curve = rows[("tdgr", "diffusion")]["curves"]
    assert curve["n"] == 3 and len(curve["median"]) == 11


# ---------------------------------------------------------------------------------- runs on Ray: stop, go on
@pytest.fixture(scope="module")
def lifelong_cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("lh-cache")


def test_progress_in_a_pipe_writes_at_events_and_every_so_often(monkeypatch):
    from experiments.runner import Progress

    clock = [1000.0]
    monkeypatch.setattr(time, "time", lambda: clock[0])
    stream = io.StringIO()
    progress = Progress("t", 2, stream=stream, live=False, every=600.0)
    counts = {"running": 1, "not started": 1}
    progress.update(counts, None, event="[experiments] a: running")
    progress.update(counts, None)  # no event, too soon: nothing
    clock[0] += 599
    progress.update(counts, None)
    assert stream.getvalue().splitlines() == ["[experiments] a: running",
                                              "[experiments] t: 0/2 done, 1 running, 0 failed, 1 left; 0 s elapsed"]
    clock[0] += 1  # ten minutes without an event: the counts again, with the time
    progress.update(counts, None)
    assert stream.getvalue().splitlines()[-1] == ("[experiments] t: 0/2 done, 1 running, 0 failed, 1 left; "
                                                  "10 min 00 s elapsed")
    done = {"done": 1, "running": 1}  # a quiet refresh sees a run done before its task's end is an event
    progress.update(done, None)
    progress.update(done, None, event="[experiments] b: done")
    assert stream.getvalue().splitlines()[-2:] == ["[experiments] b: done", "[experiments] t: 1/2 done, 1 running, "
                                                   "0 failed, 0 left; 10 min 00 s elapsed"]


def _wait(proc: subprocess.Popen, timeout: float) -> str:
    out, _ = proc.communicate(timeout=timeout)
    return out


def _one_run_table(tmp_path: Path) -> Path:
    """TWO_TASK_TABLE cut to one run: Finetune, seed 1."""
    table = tmp_path / "one-run.yaml"
    table.write_text(TWO_TASK_TABLE.replace("seeds: {smoke: [1, 2]}", "seeds: {smoke: [1]}")
                     .replace("[finetune, tdgr]", "[finetune]").replace("{strategy: tdgr}", "{strategy: finetune}"))
    return table


@pytest.mark.slow
def test_killed_harness_goes_on_to_the_same_report(tmp_path, lifelong_cache):
    table = tmp_path / "two-task.yaml"
    table.write_text(TWO_TASK_TABLE.replace("seeds: {smoke: [1, 2]}", "seeds: {smoke: [1]}"))  # one run a strategy
    common = ["--preset", "smoke", "--records", "none"]
    whole = _harness("run", str(table), *common, "--run-root", str(tmp_path / "a"), "--out",
                     str(tmp_path / "a-report"), cache=lifelong_cache)
    out = _wait(whole, 900)
    assert whole.returncode == 0, out
    assert "2/2 done" in out and "| Finetune |" in out
    assert re.search(r"tdgr-\S+: running \(attempt 1\), its output in \S+harness.log", out), out

    root = tmp_path / "b"
    killed = _harness("run", str(table), *common, "--run-root", str(root), "--out", str(tmp_path / "b-report"),
                      cache=lifelong_cache)
    deadline = time.time() + 600
    while time.time() < deadline:  # kill it in the middle of a t-DGR run (after its first bucket's checkpoint)
        if [p for p in root.glob("lifelong/tdgr-*/checkpoints/last.ckpt")
                if not (p.parents[1] / "metrics.json").exists()]:
            break
        time.sleep(0.2)
    killed.send_signal(signal.SIGKILL)
    killed.communicate(timeout=60)
    from experiments.state import is_locked

    folders = list(root.glob("lifelong/*"))
    deadline = time.time() + 180  # Ray's node notices its driver is gone within seconds (more under load)
    while any(is_locked(f) for f in folders) and time.time() < deadline:
        time.sleep(1)
    assert folders and not any(is_locked(f) for f in folders), "a run outlived the killed harness"
    time.sleep(2)
    assert not [ln for ln in subprocess.run(["ps", "-ww", "-eo", "args"], capture_output=True, text=True).stdout
                .splitlines() if "lifelong.fit" in ln and str(root) in ln], "a front door outlived the harness"
    unfinished = sorted(f.name for f in folders if not (f / "metrics.json").exists())
    assert unfinished, "killed too late to test anything"
    begun = {name for name in unfinished if (root / "lifelong" / name / "config.yaml").exists()}

    status = _harness("status", str(table), *common, "--run-root", str(root), cache=lifelong_cache)
    text = _wait(status, 120)
    assert "done" in text and ("stopped" in text or "not started" in text), text

    again = _harness("run", str(table), *common, "--run-root", str(root), "--out", str(tmp_path / "b-report"),
                     cache=lifelong_cache)
    out = _wait(again, 900)
    logs = "\n".join(f"--- {n}:\n" + (root / "lifelong" / n / "harness.log").read_text()[-4000:]
                     for n in unfinished if (root / "lifelong" / n / "harness.log").is_file())
    assert again.returncode == 0 and "2/2 done" in out, out[-4000:] + logs
    assert _rows(tmp_path / "b-report") == _rows(tmp_path / "a-report")
    for name in unfinished:  # every run the kill interrupted after its config was written went on with --resume
        h = json.loads((root / "lifelong" / name / "harness.json").read_text())
        assert h["state"] == "done" and (h["resumed"] or name not in begun), (name, h)
        assert "--resume" in " ".join(h["command"]) or not h["resumed"]
    assert any(json.loads((root / "lifelong" / n / "harness.json").read_text())["resumed"] for n in unfinished)


@pytest.mark.slow
def test_sigterm_stops_the_harness_in_one_line_and_its_run_with_it(tmp_path, lifelong_cache):
    table = _one_run_table(tmp_path)
    root = tmp_path / "runs"
    harness = _harness("run", str(table), "--preset", "smoke", "--records", "none", "--run-root", str(root),
                       cache=lifelong_cache)
    deadline = time.time() + 300
    while time.time() < deadline and not list(root.glob("lifelong/*/config.yaml")):  # its run has begun
        time.sleep(0.2)
    harness.send_signal(signal.SIGTERM)
    out = _wait(harness, 120)
    assert harness.returncode == 130, out
    assert "experiments: stopped; run the same command again to go on" in out, out
    assert "SIGTERM received" not in out, out  # Ray's abort with a stack dump, before
    from experiments.state import is_locked

    folders = list(root.glob("lifelong/*"))
    deadline = time.time() + 120
    while any(is_locked(f) for f in folders) and time.time() < deadline:
        time.sleep(1)
    assert folders and not any(is_locked(f) for f in folders), "the run outlived the stopped harness"
    assert not (folders[0] / "metrics.json").exists(), "stopped too late to test anything"


def test_a_dead_ray_worker_is_named_in_one_line():
    import ray.exceptions

    from experiments.runner import worker_failure

    oom = ray.exceptions.OutOfMemoryError(
        "1 worker(s) were killed due to the node running low on memory. Memory on the node (IP: 10.0.0.1, ID: ab) "
        "was 22.52GB used / 23.54GB limit (0.956757)\nOOM kill reason: ...\nObject store memory usage: ...")
    assert worker_failure(oom) == ("Ray stopped it: the node ran low on memory (22.52GB used of 23.54GB; Ray stops "
                                   "work above 95%)")
    crashed = worker_failure(ray.exceptions.WorkerCrashedError())
    assert crashed.startswith("its Ray worker died (WorkerCrashedError: ") and "\n" not in crashed


@pytest.mark.slow
def test_a_run_whose_ray_worker_dies_is_retried_saying_why(tmp_path, lifelong_cache):
    table = _one_run_table(tmp_path)
    root = tmp_path / "runs"
    harness = _harness("run", str(table), "--preset", "smoke", "--records", "none", "--run-root", str(root),
                       "--out", str(tmp_path / "report"), cache=lifelong_cache)
    deadline, front_door = time.time() + 300, None
    while time.time() < deadline and front_door is None:  # the run's front door, started by a Ray worker
        rows = subprocess.run(["ps", "-ww", "-eo", "pid,ppid,args"],  # -ww: whole lines, not the 80 columns of a pipe
                              capture_output=True, text=True).stdout.splitlines()
        front_door = next((r.split() for r in rows if "lifelong.fit" in r and str(root) in r), None)
        time.sleep(0.2)
    assert front_door is not None, "the run never started"
    os.kill(int(front_door[1]), signal.SIGKILL)  # its Ray worker, as Ray's memory monitor or a crash would end it
    out = _wait(harness, 600)
    assert harness.returncode == 0 and "1/1 done" in out, out
    assert re.search(r"finetune-\S+: its Ray worker died \(\w+Error: [^\n]+\); retrying", out), out
    log = next(root.glob("lifelong/*/harness.log")).read_text()
    assert "[experiments] attempt 1 ended: its Ray worker died (" in log, log[-2000:]


@pytest.mark.slow
def test_a_failing_run_is_retried_then_reported_failed_and_the_table_still_prints(tmp_path, lifelong_cache):
    table = tmp_path / "bad.yaml"  # a learning rate that overflows: the front door stops on it and exits 1
    table.write_text(TWO_TASK_TABLE.replace('set: ["trainer.progress_bar=false"]', 'set: ["train.lr=1e30"]')
                     .replace("strategy: [finetune, tdgr]", "strategy: [finetune]")
                     .replace("reference: {strategy: tdgr}", "reference: {strategy: finetune}"))
    ones, twos = (s.run_id for s in load_table(table).runs("smoke"))
    damaged = tmp_path / "runs" / "lifelong" / twos  # seed 2: stopped, its config.yaml cut short
    damaged.mkdir(parents=True)
    (damaged / "config.yaml").write_text("seed: [2\n")
    proc = _harness("run", str(table), "--preset", "smoke", "--seeds", "1,2", "--parallel", "1", "--records", "none",
                    "--run-root", str(tmp_path / "runs"), "--out", str(tmp_path / "report"), cache=lifelong_cache)
    out = _wait(proc, 300)
    assert proc.returncode == 1, out
    assert "retrying" in out and "failed (exit 1)" in out and "NaN or infinite" in out and "1 at a time" in out
    assert "exit 2, a usage error or a damaged run folder: not retried" in out, out
    assert "| Finetune (ref) | failed |" in out
    data = json.loads((tmp_path / "report" / "report.json").read_text())
    assert data["rows"][0]["runs"]["1"]["state"] == "failed"
    harnesses = {p.parent.name: json.loads(p.read_text()) for p in (tmp_path / "runs").glob("lifelong/*/harness.json")}
    first, second = harnesses[ones], harnesses[twos]
    assert first["attempt"] == 2 and first["state"] == "failed" and "NaN or infinite" in first["error"]
    assert second["attempt"] == 1 and second["state"] == "failed" and "config.yaml" in second["error"]
    before, after = sorted(harnesses.values(), key=lambda h: h["started"])
    assert before["finished"] <= after["started"], "--parallel 1 ran two runs at once"


def test_a_table_setting_what_no_config_has_is_refused_before_any_run(tmp_path, capsys):
    for setting, why in (("train.lr=-1", "config key 'train.lr' must be > 0, got -1.0"),
                         ("train.lrr=1", "unknown config key 'train.lrr'")):
        table = _write(tmp_path / "bad.yaml", TWO_TASK_TABLE.replace('"trainer.progress_bar=false"', f'"{setting}"'))
        assert main(["run", str(table), "--preset", "smoke", "--records", "none", "--run-root", str(tmp_path / "r"),
                     "--dry-run"]) == 2
        err = capsys.readouterr()
        first = load_table(table).runs("smoke")[0].run_id
        assert f"run {first} of the table: {why}" in err.err and "python -m" not in err.out
        assert not (tmp_path / "r").exists()
    table = _write(tmp_path / "bad.yaml", TWO_TASK_TABLE.replace("metrics: [average_success, forgetting]",
                                                                 "metrics: [average_succes]"))
    with pytest.raises(UsageError, match="unknown metric 'average_succes' .accepted: average_success, forward_tr"):
        load_table(table)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_a_two_node_ray_cluster_runs_a_table(tmp_path, lifelong_cache):
    ray_bin = Path(sys.executable).with_name("ray")
    if not ray_bin.exists():
        ray_bin = Path(shutil.which("ray") or "ray")
    port = _free_port()
    env = _env(lifelong_cache)
    opts = ["--num-cpus=1", "--object-store-memory=80000000", "--disable-usage-stats", "--block"]
    head = subprocess.Popen([str(ray_bin), "start", "--head", f"--port={port}", "--include-dashboard=false", *opts],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    nodes = [head]
    try:
        time.sleep(8)
        nodes.append(subprocess.Popen([str(ray_bin), "start", f"--address=127.0.0.1:{port}", *opts], env=env,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT))
        time.sleep(8)
        table = tmp_path / "two.yaml"
        table.write_text(TWO_TASK_TABLE.replace("strategy: [finetune, tdgr]", "strategy: [finetune]")
                         .replace("reference: {strategy: tdgr}", "reference: {strategy: finetune}"))
        proc = _harness("run", str(table), "--preset", "smoke", "--records", "none", "--run-root",
                        str(tmp_path / "runs"), "--out", str(tmp_path / "report"), "--address",
                        f"127.0.0.1:{port}", cache=lifelong_cache)
        out = _wait(proc, 600)
        assert proc.returncode == 0, out
        assert "2/2 done" in out
        used = {json.loads(p.read_text())["node"] for p in (tmp_path / "runs").glob("lifelong/*/harness.json")}
        assert len(used) == 2, f"both runs went to one node: {used}"
    finally:
        for p in reversed(nodes):
            p.send_signal(signal.SIGTERM)
        for p in nodes:
            try:
                p.wait(timeout=60)
            except subprocess.TimeoutExpired:
                p.kill()


def test_memory_success_is_read_from_the_final_and_the_selected_weights():
    from experiments.report import metric_value

    last = {"success_rate": 0.7, "selected": {"by": "last", "step": 100}}
    chosen = {"success_rate": 0.9, "selected": {"by": "val-loss", "step": 40},
              "final": {"success_rate": 0.6, "step": 100}}
    older = {"success_rate": 0.9, "selected": {"by": "val-loss", "step": 40}}  # a record without the final weights
    assert (metric_value("memory", last, "success_final"), metric_value("memory", last, "success_selected")) \
        == (0.7, None)
    assert (metric_value("memory", chosen, "success_final"), metric_value("memory", chosen, "success_selected")) \
        == (0.6, 0.9)
    assert metric_value("memory", older, "success_final") is None
    table = load_table("memory-gym")
    assert table.thesis_value({"task": "mystery-path", "method": "vanilla"}, "success_final") == [97.3, 0.7]
    assert table.thesis_value({"task": "mystery-path", "method": "vanilla"}, "success_selected") is None



def test_a_record_without_the_final_weights_is_run_again_reported_meanwhile_and_replaced(capsys, tmp_path):
    records, root = tmp_path / "records", tmp_path / "runs"
    spec = load_table("memory-gym").runs("small", seeds=[1], only=parse_only(["task=mortar-mayhem",
                                                                              "method=vanilla"]))[0]
    rec = records / "memory" / spec.run_id
    rec.mkdir(parents=True)
    (rec / "metrics.json").write_text(json.dumps({"success_rate": 0.25, "selected": {"by": "val-loss"}}))
    st = state_of(spec, root, records)
    assert st.state == "outdated" and "final weights" in st.error and st.folder == rec
    assert main(["run", "memory-gym", "--seeds", "1", "--only", "task=mortar-mayhem", "--only", "method=vanilla",
                 "--run-root", str(root), "--records", str(records), "--dry-run"]) == 0
    assert f"--run-dir {root}/memory/{spec.run_id}" in capsys.readouterr().out  # a fresh run, not a resume
    assert main(["report", "memory-gym", "--seeds", "1", "--only", "task=mortar-mayhem", "--only", "method=vanilla",
                 "--run-root", str(root), "--records", str(records), "--out", str(tmp_path / "report")]) == 0
    report = (tmp_path / "report" / "report.md").read_text()
    assert "| 1 |  | 25.0 | outdated |" in report and "Outdated records" in report
    assert _rows(tmp_path / "report")["Vanilla Transformer"]["success_selected"] == {"1": 0.25}
    # its rerun, once done in the run root, is what counts (and what `record` copies over the old record)
    (rec / "metrics.json").write_text(json.dumps({"success_rate": 0.25, "selected": {"by": "val-loss"},
                                                  "final": {"success_rate": 0.5}}))
    assert state_of(spec, root, records).state == "done"
    run = root / "memory" / spec.run_id
    run.mkdir(parents=True)
    (run / "metrics.json").write_text(json.dumps({"success_rate": 0.3, "selected": {"by": "last"}}))
    assert state_of(spec, root, records).folder == run


def test_a_memory_preset_that_selects_no_weights_says_so_in_the_selected_column(capsys, tmp_path):
    records = tmp_path / "records"
    for method, by in (("vanilla", "last"), ("attention-tuner", "val-loss")):
        spec = load_table("memory-gym").runs("small", seeds=[1], only=parse_only(["task=mystery-path",
                                                                                  f"method={method}"]))[0]
        (records / "memory" / spec.run_id).mkdir(parents=True)
        (records / "memory" / spec.run_id / "metrics.json").write_text(json.dumps(
            {"success_rate": 0.5, "selected": {"by": by}, "final": {"success_rate": 0.25}}))
    assert main(["report", "memory-gym", "--seeds", "1", "--only", "task=mystery-path", "--run-root",
                 str(tmp_path / "runs"), "--records", str(records), "--out", str(tmp_path / "report")]) == 0
    report = (tmp_path / "report" / "report.md").read_text()
    assert "| Vanilla Transformer (ref) | mystery-path | 50.0 |" in report and "| (no selection) |" in report
    assert "| AttentionTuner | mystery-path | 25.0 |" in report  # selected by held-out loss: both columns measured
    assert _rows(tmp_path / "report")["AttentionTuner"]["success_selected"] == {"1": 0.5}


def test_cache_metrics_tell_the_attention_policys_windows_scores_and_heads_apart():
    from experiments.report import metric_label, metric_value

    def row(policy, tokens, window, success, score=None, heads=None):
        return {"policy": policy, "tokens": tokens, "window": window, "success_rate": success,
                **({"score": score} if score else {}), **({"heads": heads} if heads else {})}

    # one run evaluated by several tables: the default window (K // 2) first, a 2-token window after it, then
    # other scores and every head's mean at the default window (rows of an older memory.evaluate have no score)
    rows = [row("full", None, None, 1.0), row("attention", 8, 4, 0.05), row("recency", 8, 4, 0.04),
            row("attention", 8, 2, 1.0), row("attention", 16, 2, 0.9), row("attention", 8, 4, 0.99, "key"),
            row("attention", 8, 4, 0.5, "max", "all"), row("attention", 8, 4, 0.6, "relative", [[0, 0]])]
    metrics = {"after": {"rows": rows}}
    assert metric_value("memory", metrics, "cache:full") == 1.0
    assert metric_value("memory", metrics, "cache:8/attention") == 0.05  # the default window, not the last row
    assert metric_value("memory", metrics, "cache:8/attention/w2") == 1.0
    assert metric_value("memory", metrics, "cache:8/recency") == 0.04
    assert metric_value("memory", metrics, "cache:16/attention") is None  # only a 2-token window was evaluated
    assert metric_value("memory", metrics, "cache:8/attention/w3") is None
    assert metric_label("cache:8/attention/w2") == "K=8 attention, window 2"
    assert metric_label("cache:16/recency") == "K=16 recency"
    assert metric_value("memory", metrics, "cache:8/attention/key") == 0.99
    # a row over other trials than the run's own evaluation (memory.evaluate --trials 200) is not the table's
    ad_hoc = {**row("full", None, None, 0.5), "trials": 200}
    own = {"after": {"rows": [{**r, "trials": 1000} for r in rows] + [ad_hoc]}, "eval": {"trials": 1000}}
    assert metric_value("memory", own, "cache:full") == 1.0
    assert metric_value("memory", {**own, "eval": {"trials": 200}}, "cache:full") == 0.5
    assert metric_value("memory", own, "cache:full", trials=200) == 0.5  # a table whose after step asks --trials 200
    assert metric_value("memory", metrics, "cache:8/attention/all") == 0.5
    assert metric_value("memory", metrics, "cache:8/attention/relative") == 0.6
    assert metric_value("memory", metrics, "cache:8/attention/w2/key") is None
    assert metric_label("cache:16/attention/w2/key") == "K=16 attention, window 2, key score"
    for bad, why in (("cache:8/attention/x2", "'x2' does not fit cache:K/POLICY"),
                     ("cache:8/attention/key/max", "'max' does not fit"), ("cache:8/attention/key/w2", "'w2' does"),
                     ("cache:8/attention/w7", "a window of 7 does not fit K = 8")):
        with pytest.raises(ValueError, match=why):
            metric_value("memory", metrics, bad)
    table = load_table("bounded-cache-window")
    assert "cache:8/attention/w2" in table.metrics and table.after[-1] == "2"


AFTER_TABLE = """
table: cache-after
chapter: memory
title: a memory table with an after step
axes:
  task: [hallway]
  method: [vanilla]
metrics: ["cache:full", "cache:4/recency"]
reference: {method: vanilla}
seeds: {smoke: [1]}
after: {module: memory.evaluate, args: [--tokens, "4", --policies, recency, --trials, "8"]}
"""


@pytest.mark.slow
def test_an_after_step_runs_on_the_finished_run_once_and_feeds_the_report(tmp_path, lifelong_cache, monkeypatch):
    from experiments.report import build_rows
    from experiments.runner import execute
    from experiments.state import read_harness, run_dir, state_of

    monkeypatch.setenv("LONGHORIZON_CACHE", str(lifelong_cache))
    path = tmp_path / "cache-after.yaml"
    path.write_text(AFTER_TABLE)
    table = load_table(path)
    (spec,) = table.runs("smoke")
    root = tmp_path / "runs"
    folder = run_dir(root, spec)
    assert state_of(spec, root, None).state == "not started"
    result = execute(spec, str(folder), 1, "cpu", 1)
    assert result["rc"] == 0, (folder / "harness.log").read_text()[-3000:]
    st = state_of(spec, root, None)
    assert st.state == "done"
    rows = json.loads((folder / "cache_budget.json").read_text())["rows"]
    assert [(r["policy"], r["tokens"], r["trials"]) for r in rows] == [("full", None, 8), ("recency", 4, 8)]
    (row,) = build_rows(table, [st])
    assert row["metrics"]["cache:full"]["values"] == {"1": rows[0]["success_rate"]}
    assert row["metrics"]["cache:4/recency"]["values"] == {"1": rows[1]["success_rate"]}
    fit_seconds = read_harness(folder)["seconds"]

    # Another table asking for another budget on the same run: the run is trained, only the after step runs.
    wider = load_table(_write(tmp_path / "wider.yaml", AFTER_TABLE.replace('"4"', '"2"')
                              .replace("cache:4/recency", "cache:2/recency")))
    (other,) = wider.runs("smoke")
    assert other.run_id == spec.run_id and state_of(other, root, None).state == "trained"
    metrics_before = (folder / "metrics.json").stat().st_mtime_ns
    assert execute(other, str(folder), 1, "cpu", 1)["rc"] == 0
    assert (folder / "metrics.json").stat().st_mtime_ns == metrics_before, "the trained run was run again"
    harness = read_harness(folder)
    assert harness["seconds"] == fit_seconds and harness["after_seconds"] > 0
    assert state_of(other, root, None).state == "done" and state_of(spec, root, None).state == "done"
    assert [r["tokens"] for r in json.loads((folder / "cache_budget.json").read_text())["rows"]] == [None, 4, 2]
    log = (folder / "harness.log").read_text()
    assert log.count("-m memory.fit") == 1 and log.count("-m memory.evaluate") == 2


def test_an_axis_with_labels_names_its_runs_by_them_and_refuses_an_unlabelled_value(tmp_path):
    text = ("table: mine\nchapter: memory\naxes:\n  task: [hallway]\n  method: [attention-tuner]\n"
            "  layers: {labels: {first: [0], last: [-1]}, default: first}\nmetrics: [success]\n")
    first, last = load_table(_write(tmp_path / "mine.yaml", text)).runs("small", seeds=[1])
    assert first.run_id == "hallway-small-attention-tuner-1"
    assert last.run_id == "hallway-small-attention-tuner-layers=last-1"
    assert "tuner.layers=[-1]" in last.arguments and last.axes["layers"] == "last"
    with pytest.raises(UsageError, match="axis 'layers': value 'middle' has no label .labels: first, last."):
        load_table(_write(tmp_path / "bad.yaml", text.replace("default: first}", "default: first, values: [middle]}")))


@pytest.mark.parametrize("change, why", [
    (("seeds: {smoke: [1, 2]}", "seeds: {smoke: [a]}"), "seeds: smoke needs a list of integer seeds, got ['a']"),
    (("seeds: {smoke: [1, 2]}", "seeds: [1, 2]"), "seeds: map each preset to its seeds"),
    (("seeds: {smoke: [1, 2]}", "seeds: {smok: [1]}"), "seeds: unknown preset 'smok' (accepted: smoke, small, paper)"),
    (("reference: {strategy: tdgr}", "reference: {strategy: dgr}"),
     "reference: strategy=dgr is not a value of the axis (values: finetune, tdgr)"),
    (("tasks: [\"hammer,push-wall\"]", "tasks: [\"hammer,push-wall\"]\n  lr: {values: [1], sett: train.lr}"),
     "axis 'lr': unknown key 'sett' (accepted: values, flag, set, default, applies_to, labels)"),
    (("set: [", "thesis: [{strategy: tdgr, sucess: [1, 2]}]\nset: ["),
     "thesis row 1: 'sucess' is neither an axis nor a metric of the table"),
    (("set: [", "thesis: [{strategy: tdgr, forgetting: abc}]\nset: ["),
     "thesis row 1: forgetting must be a number or [mean, ci90], got 'abc'"),
    (("set: [", "claims: [{claim: x, above: [{strategy: tdgr}, {strategy: dgr}]}]\nset: ["),
     "claim 'x': strategy=dgr is not a value of the axis"),
    (("set: [", "claims: [{claim: x, metric: succes, above: [{strategy: tdgr}, {strategy: finetune}]}]\nset: ["),
     "claim 'x': unknown metric 'succes'"),
])
def test_a_table_file_naming_what_it_does_not_have_is_refused_when_it_loads(change, why, tmp_path):
    text = TWO_TASK_TABLE.replace(*change)
    assert text != TWO_TASK_TABLE
    with pytest.raises(UsageError, match=re.escape(why)):
        load_table(_write(tmp_path / "mine.yaml", text))


def test_plan_status_and_record_refuse_what_cannot_be_meant(tmp_path, capsys):
    plan = _write(tmp_path / "plan.yaml", "prest: smoke\nsteps:\n  - {table: ltmb}\n")
    assert main(["plan", str(plan), "--status"]) == 2
    assert "unknown key 'prest' (accepted: preset, steps)" in capsys.readouterr().err
    assert main(["status", "ltmb", "--preset", "small", "--parallel", "0"]) == 2
    assert "--parallel 0: must be at least 1" in capsys.readouterr().err
    assert main(["status", "ltmb", "--preset", "small", "--run-root", str(tmp_path / "runz"), "--records", "none"]) == 0
    out = capsys.readouterr()  # a misspelt run root: every run not started, and a line saying which folder was read
    assert f"--run-root {tmp_path / 'runz'}: no such folder" in out.err and "18 not started" in out.out
    (tmp_path / "runs").mkdir()
    assert main(["record", "ltmb", "--preset", "small", "--run-root", str(tmp_path / "runs"),
                 "--records", str(tmp_path)]) == 2
    assert "none of the 18 selected runs has finished under --run-root" in capsys.readouterr().err


def test_a_table_refuses_an_after_module_it_does_not_know(tmp_path, capsys):
    path = _write(tmp_path / "bad.yaml", AFTER_TABLE.replace("module: memory.evaluate", "module: os.system"))
    with pytest.raises(UsageError, match=r"after: module 'os.system' \(accepted for memory: memory.evaluate\)"):
        load_table(path)
    path = _write(tmp_path / "bad.yaml", AFTER_TABLE.replace('args: [--tokens, "4"', 'args: [--tokens, "1"'))
    assert main(["run", str(path), "--preset", "smoke", "--records", "none", "--run-root", str(tmp_path / "r"),
                 "--dry-run"]) == 2  # its arguments, parsed as the step would parse them, before any run
    err = capsys.readouterr()
    assert "after: memory.evaluate --tokens 1 " in err.err and "integers >= 2" in err.err and not err.out


@pytest.mark.parametrize("chapter, axes, why", [
    ("lifelong", "strategy: [finetune, 'tdgr,ewc', tdrg]\n  benchmark: [cw10]",
     "axis 'strategy': unknown strategy 'tdrg'; accepted: finetune, multitask, tdgr"),
    ("lifelong", "strategy: [finetune]\n  benchmark: [cw30]",
     "axis 'benchmark': unknown benchmark 'cw30'; accepted: cw10"),
    ("lifelong", "strategy: [finetune]\n  tasks: ['hammer,push-wal']",
     "axis 'tasks': unknown Meta-World task 'push-wal'; accepted: assembly-v3"),
    ("memory", "method: [vanilla]\n  task: [hallway, halway]", "axis 'task': unknown task 'halway'; accepted: "),
    ("memory", "method: [attention-tuner, rnn]\n  task: [hallway]",
     "axis 'method': unknown method 'rnn'; accepted: attention-tuner, vanilla"),
])
def test_a_table_naming_what_its_front_door_does_not_know_is_refused_before_any_run(tmp_path, chapter, axes, why):
    path = _write(tmp_path / "mine.yaml", f"table: mine\nchapter: {chapter}\naxes:\n  {axes}\nmetrics: [success]\n")
    with pytest.raises(UsageError, match=re.escape(f"{path}: {why}")):
        load_table(path)


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_a_run_stops_within_seconds_of_its_harness_dying_and_only_then(tmp_path):
    from experiments.runner import HarnessGone, Process, _run_logged, _start_time

    me = Process.this()
    assert me.alive() and Process("another-machine", me.pid, me.started).alive()
    assert not Process(me.host, me.pid, "0").alive()  # the same pid, a different process
    harness = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(2)"])
    watched = Process(me.host, harness.pid, _start_time(harness.pid))
    assert watched.alive()
    assert _run_logged([sys.executable, "-c", "print('short')"], tmp_path, 1, 1, watched) == 0
    pid_file = tmp_path / "child.pid"
    child = f"import os, time; open({str(pid_file)!r}, 'w').write(str(os.getpid())); time.sleep(120)"
    start = time.time()
    with pytest.raises(HarnessGone):
        _run_logged([sys.executable, "-c", child], tmp_path, 1, 1, watched)
    assert time.time() - start < 30  # the harness lived 2 s; the child would have slept 120 s
    harness.wait()
    assert not Path(f"/proc/{pid_file.read_text()}").exists(), "the run outlived its harness"
    assert "short" in (tmp_path / "harness.log").read_text()


def test_a_killed_attempt_counts_up_to_its_last_heartbeat_and_an_after_step_is_kept_apart():
    from experiments.runner import seconds_before

    assert seconds_before({}, trained=False) == 0.0
    assert seconds_before({"state": "failed", "seconds": 40.0}, trained=False) == 40.0
    killed = {"state": "running", "seconds": 40.0, "started": 100.0, "heartbeat": 160.0}
    assert seconds_before(killed, trained=False) == 100.0
    assert seconds_before({**killed, "after_started": 130.0}, trained=True) == 70.0  # killed in its after step
    assert seconds_before({**killed, "heartbeat": None}, trained=False) == 40.0  # killed before its first beat
    assert seconds_before({"state": "done", "seconds": 50.0}, trained=False) == 0.0  # run anew
    assert seconds_before({"state": "done", "seconds": 50.0}, trained=True) == 50.0  # only its after step left


def test_status_reads_where_a_run_stands_from_its_log(tmp_path):
    from experiments.state import LOG_FILE, progress_of

    log = tmp_path / LOG_FILE
    assert progress_of(tmp_path) is None
    log.write_text("[experiments] attempt 1 on host: -m memory.fit ...\n"
                   "[memory] expert demonstrations (mystery-path): 400/4000, 31 s\n")
    assert progress_of(tmp_path) == "demonstrations 400/4000"
    with log.open("a") as f:
        f.write("[memory] epoch 15/50: loss 0.5, success 0.8350 (2 h in all)\nGPU available: False\n")
    assert progress_of(tmp_path) == "epoch 15/50"
    with log.open("a") as f:
        f.write("[memory] evaluating (mystery-path): 300/1000, 80 s\n")
    assert progress_of(tmp_path) == "evaluating 300/1000 (mystery-path)"
    log.write_text("[lifelong] bucket 8/10 (shelf-place-v3): start (epoch 210)\n[tdgr] bucket 8: replayed 173700\n")
    assert progress_of(tmp_path) == "bucket 8/10"


def test_a_run_folder_a_front_door_holds_by_hand_reads_as_running_and_is_left_alone(tmp_path):
    from experiments.runner import execute
    from experiments.state import run_dir

    spec = load_table("ltmb").runs("small")[0]
    folder = run_dir(tmp_path, spec)
    folder.mkdir(parents=True)
    (folder / "config.yaml").write_text("task: hallway\nmethod: vanilla\nseed: 1\n")
    (folder / "harness.json").write_text(json.dumps({"state": "running", "started": time.time() - 3600}))
    assert state_of(spec, tmp_path, None).state == "stopped"  # a harness attempt an hour ago, killed
    holder = subprocess.Popen(  # memory.fit --resume started by hand, as far as the folder can tell
        [sys.executable, "-c", "import sys; from configs import RunFolder; RunFolder.open(sys.argv[1]); "
         "print('held', flush=True); sys.stdin.read()", str(folder)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        now = state_of(spec, tmp_path, None)
        assert now.state == "running" and now.seconds is None  # not the old attempt's clock
        result = execute(spec, str(folder), threads=1, accelerator=None, attempt=1)
        assert result["rc"] is None and result["busy"]  # not run beside it
        assert not (folder / "harness.log").exists()
    finally:
        holder.kill()
        holder.wait()
    assert state_of(spec, tmp_path, None).state == "stopped"


def test_a_memory_runs_curve_keeps_the_last_row_of_a_step_logged_twice(tmp_path):
    """An epoch cut off by a kill and redone after ``--resume`` is logged twice in metrics.csv: the curve the report
    plots has each step once, with the redone epoch's value."""
    from types import SimpleNamespace

    from experiments.report import curve_of

    log = tmp_path / "logs" / "csv"
    log.mkdir(parents=True)
    (log / "metrics.csv").write_text("epoch,eval/success,step\n0,0.1,10\n1,0.2,20\n1,0.3,20\n2,0.5,30\n")
    assert curve_of("memory", SimpleNamespace(folder=tmp_path), {}) == ([10.0, 20.0, 30.0], [0.1, 0.3, 0.5])


def test_a_run_whose_config_differs_from_the_tables_says_which_keys_and_a_selection_reports_apart(tmp_path, capsys):
    import yaml

    from experiments.state import config_drift, run_dir

    root = tmp_path / "runs"
    spec = load_table("ltmb").runs("small", seeds=[1], only=parse_only(["task=hallway", "method=vanilla"]))[0]
    folder = run_dir(root, spec)
    folder.mkdir(parents=True)
    (config,) = importlib.import_module(spec.module).check_arguments(list(spec.arguments))
    (folder / "config.yaml").write_text(yaml.safe_dump(config))
    (folder / "metrics.json").write_text(json.dumps({"success_rate": 0.5, "selected": {"by": "last"}}))
    assert config_drift(spec, folder) == []
    # what the machine resolved (precision, threads) is not the table's to set; a key added since is no difference
    config["trainer"].update(precision="32-true" if config["trainer"]["precision"] != "32-true" else "bf16-mixed",
                             threads=7, a_key_dropped_since=1)
    (folder / "config.yaml").write_text(yaml.safe_dump(config))
    assert config_drift(spec, folder) == []
    lr = config["train"]["lr"]
    config["train"]["lr"] = lr * 2
    (folder / "config.yaml").write_text(yaml.safe_dump(config))
    assert config_drift(spec, folder) == [f"train.lr: {lr * 2!r} (the table's: {lr!r})"]
    refused = dataclasses.replace(spec, arguments=(*spec.arguments, "--set", "no_such_section.key=1"))
    (line,) = config_drift(refused, folder)
    assert line.startswith("the table's command is refused now") and "no_such_section" in line
    assert main(["status", "ltmb", "--seeds", "1", "--only", "task=hallway", "--only", "method=vanilla",
                 "--run-root", str(root), "--records", "none"]) == 0
    assert f"config differs from the table's: train.lr: {lr * 2!r}" in capsys.readouterr().out
    assert main(["report", "ltmb", "--seeds", "1", "--only", "task=hallway", "--only", "method=vanilla",
                 "--run-root", str(root), "--records", "none", "--out", str(tmp_path / "report")]) == 0
    report = (tmp_path / "report" / "report.md").read_text()
    assert "Runs whose config differs" in report and f"`{spec.run_id}`): train.lr: {lr * 2!r}" in report
    committed = (REPO / "docs/results/ltmb-small/report.md").read_text()
    assert main(["report", "ltmb", "--seeds", "1", "--only", "task=hallway", "--run-root", str(root),
                 "--records", "none"]) == 0  # a selection's report goes beside its runs, not over the committed one
    assert (root / "reports" / "ltmb-small" / "report.md").is_file()
    assert (REPO / "docs/results/ltmb-small/report.md").read_text() == committed
    (folder / "metrics.json").unlink()  # stopped: `run` resumes it with its own config, and says so
    assert main(["run", "ltmb", "--seeds", "1", "--only", "task=hallway", "--only", "method=vanilla",
                 "--run-root", str(root), "--records", "none", "--dry-run"]) == 0
    out = capsys.readouterr()
    assert f"--resume {folder}" in out.out and f"{spec.run_id}: resumes with its own config.yaml" in out.err
