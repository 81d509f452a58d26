"""Generative replay (t-DGR, DGR, CRIL) on real Meta-World demonstrations at smoke sizes: the replay budget and its
timestep coverage, labels from the previous learner, the batch mix, every strategy end to end through
``lifelong.fit.main`` on a two-task and on a BB10-shaped blurry stream, kill -9 and resume, refused generators."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import lightning.pytorch as pl
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from callbacks.replay.budget import (
    check_ratio,
    num_trajectories,
    replay_count,
    spread_evenly,
    trajectory_lengths,
)
from callbacks.replay.generation import flatten_units
from callbacks.replay.tdgr import DGRStrategy, TDGRStrategy
from configs import ConfigError, RunFolder, to_dict
from configs.keys import ACTION, OBS, TASK, TIMESTEP, TRAJECTORY
from envs.metaworld import Benchmark, BucketPart, collect_demonstrations
from envs.metaworld.benchmarks import Bucket
from lifelong import fit
from lifelong import run as lifelong_run
from lifelong.config import load_config
from lifelong.data import load_tensordict
from lifelong.learner import Learner

TASKS = ("hammer", "push-wall", "faucet-close")


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    """Smoke demonstrations (3 per task) and the 2 held-out ones per task of the replay-quality curve."""
    root = tmp_path_factory.mktemp("demos")
    for task in TASKS:
        collect_demonstrations(task, n=3, max_steps=200, seed=0, cache_dir=root, workers=1, progress=False)
        collect_demonstrations(task, n=2, max_steps=200, seed=1000, cache_dir=root, workers=1, progress=False)
    return root


def args(cache: Path, tmp: Path, strategy: str, *extra: str, tasks: str | None = "hammer,push-wall") -> list[str]:
    out = ["--strategy", strategy, "--preset", "smoke", "--accelerator", "cpu",
           "--set", f"data.cache_dir={cache}", "--set", f"eval.reference_dir={tmp / 'reference'}",
           "--set", "trainer.progress_bar=false", "--set", "eval.workers=1", "--set", "eval.episodes=1",
           "--set", "eval.max_steps=20", "--set", "trainer.threads=1", *extra]
    return ["--tasks", tasks, *out] if tasks else out


def strategy_dir(run: Path) -> Path:
    (d,) = list((run / "strategy_state").iterdir())
    return d


def learner_from(ckpt: Path) -> Learner:
    state = torch.load(ckpt, map_location="cpu", weights_only=False)
    learner = Learner(**state["hyper_parameters"])
    learner.load_state_dict(state["state_dict"])
    return learner


def blurry_benchmark() -> Benchmark:
    """BB10's rule on its first three tasks: task i's demonstrations split evenly over buckets i-1, i, i+1."""
    spread = {0: (0, 1), 1: (0, 1, 2), 2: (1, 2)}
    buckets = [[] for _ in range(3)]
    for t, bs in spread.items():
        for m, b in enumerate(bs):
            buckets[b].append(BucketPart(task=t, start=m / len(bs), stop=(m + 1) / len(bs)))
    return Benchmark(name="bb10", tasks=tuple(f"{t}-v3" for t in TASKS), buckets=tuple(Bucket(parts=tuple(p))
                                                                                     for p in buckets))


# -- the replay budget, without a generator ------------------------------------------------------------------
def test_replay_count_and_ratio_validation():
    assert [replay_count(100, r) for r in (0.5, 0.75, 0.9)] == [100, 300, 900]
    assert replay_count(3, 0.9) == 27 and replay_count(7, 0.0) == 0
    assert spread_evenly(10, 3) == [4, 3, 3] and sum(spread_evenly(901, 7)) == 901
    for bad in (1.0, -0.1, 1.5, "x"):
        with pytest.raises(ConfigError, match=r"\[0, 1\)"):
            check_ratio(bad)


def test_replay_ratio_flag_is_validated(cache, tmp_path, capsys):
    assert fit.main(args(cache, tmp_path, "tdgr", "--replay-ratio", "1.0", "--run-dir", str(tmp_path / "r"))) == 2
    err = capsys.readouterr().err
    assert "replay ratio must be in [0, 1)" in err and "1.0" in err
    assert not (tmp_path / "r").exists()  # refused before a run folder is made
    assert fit.main(args(cache, tmp_path, "dgr", "--generator", "vae", "--run-dir", str(tmp_path / "g"))) == 2
    err = capsys.readouterr().err
    assert "'vae'" in err and "diffusion" in err and "gan" in err and not (tmp_path / "g").exists()


def test_replay_ratio_sweep_runs_each_ratio_into_its_own_folder(cache, tmp_path, capsys):
    parent = tmp_path / "sweep"
    assert fit.main(args(cache, tmp_path, "dgr", "--replay-ratio", "0.5,0.75", "--run-dir", str(parent))) == 0
    assert sorted(p.name for p in parent.iterdir() if p.is_dir()) == ["r0.5", "r0.75"]
    for ratio, trajectories in ((0.5, 3), (0.75, 9)):  # n = r |D| / (1 - r) with |D| = 3
        run = parent / f"r{ratio:g}"
        assert "replay_ratio: " + str(ratio) in (run / "config.yaml").read_text()
        replay = load_tensordict(strategy_dir(run) / "bucket-02" / "replay")
        assert torch.unique(replay[TRAJECTORY]).numel() == trajectories
    assert "replay ratio -> average success: 0.5: " in capsys.readouterr().out
    assert fit.main(args(cache, tmp_path, "dgr", "--replay-ratio", "0.5,x")) == 2
    assert "--replay-ratio must be a number" in capsys.readouterr().err


@pytest.mark.parametrize("extra, message", [
    (("--replay-ratio", ","), "--replay-ratio ',' has an empty item"),
    (("--replay-ratio", "0.5,0.5"), "--replay-ratio names 0.5 twice"),
    (("--seed", "1,1"), "--seed names 1 twice"),
    (("--seed", "1,-2"), "config key 'seed' must be an integer in [0, 4294967295], got -2"),
    (("--tasks", ""), "--tasks '' has an empty item"),
    (("--accelerator", "bogus"), "config key 'trainer.accelerator' must be one of auto, cpu, gpu, cuda, mps"),
    (("--strategy", "ewc", "--ewc-lambda", "-5"), "'strategy_options.ewc.lam': lam must be a finite number >= 0"),
    (("--strategy", "packnet", "--set", "strategy_options.packnet.prune=1.5"),
     "'strategy_options.packnet.prune': prune must be in [0, 1), got 1.5"),
    (("--set", "strategy_options.tdgr.max_timestep=0"),  # each option's own check names the whole key
     "config key 'strategy_options.tdgr.max_timestep': max_timestep must be an integer >= 1, got 0"),
    (("--set", "strategy_options.tdgr.priority=loss"),
     "config key 'strategy_options.tdgr.priority': priority must be one of uniform, drift, got 'loss'"),
    (("--set", "strategy_options.tdgr.replay_ratio=1.5"),
     "config key 'strategy_options.tdgr.replay_ratio': replay ratio must be in [0, 1)"),
    (("--strategy", ","), "--strategy ',' has an empty item"),
    (("--set", "train.epochs_per_bucket=0"), "'train.epochs_per_bucket' must be >= 1, got 0"),
    (("--set", "trainer.threads=0"), "'trainer.threads' must be null (torch's default) or >= 1, got 0"),
    (("--set", "strategy_options.tdgr.generator_checkpoint=notes.txt"), "'notes.txt' is not a generator checkpoint"),
    (("--set", "strategy_options.tdgr.generator_checkpoint=missing.ckpt"), "no file at 'missing.ckpt'"),
    (("--set", "strategy_options.tdgr.temperature=2"),  # a misspelt option, named with those tdgr takes
     "'strategy_options.tdgr.temperature': tdgr has no such option; accepted: generation_chunk, generator,"),
])
def test_bad_sweeps_sizes_and_checkpoints_are_refused_before_a_run_folder(cache, tmp_path, capsys, extra, message,
                                                                         monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "notes.txt").write_text("# not a checkpoint\n")
    assert fit.main(args(cache, tmp_path, "tdgr", *extra, "--run-dir", str(tmp_path / "r"))) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_demonstrations_longer_than_the_generator_are_refused_up_front(cache, tmp_path, capsys):
    code = fit.main(args(cache, tmp_path, "cril", "--set", "data.max_steps=300", "--run-dir", str(tmp_path / "r")))
    assert code == 2
    err = capsys.readouterr().err
    assert "data.max_steps=300" in err and "strategy_options.cril.max_timestep=200" in err
    assert not (tmp_path / "r").exists()


def _steps(lengths: dict[int, list[int]]) -> TensorDict:
    rows = []
    for task, ls in lengths.items():
        for k, n in enumerate(ls):
            rows.append(TensorDict({OBS: torch.zeros(n, 39), ACTION: torch.zeros(n, 4),
                                    TASK: torch.full((n,), task), TIMESTEP: torch.arange(n),
                                    TRAJECTORY: torch.full((n,), k)}, batch_size=[n]))
    return torch.cat(rows, 0)


@pytest.mark.parametrize("replay_length", ["global", "per_task"])
def test_plan_covers_every_timestep_of_every_past_task_evenly(replay_length):
    s = TDGRStrategy(replay_ratio=0.75, replay_length=replay_length, generator_config={"window": 1})
    s.seen_tasks, s.task_lengths = [0, 1, 2], {0: 40, 1: 25, 2: 33}
    current = _steps({3: [20, 50, 30, 10, 45]})  # |D| = 5 trajectories, the longest 50
    assert num_trajectories(current) == 5 and trajectory_lengths(current) == {3: 50}
    plan = s.plan(current)
    n = replay_count(5, 0.75)
    assert n == 15 and [c for _, c, _ in plan] == [5, 5, 5] and [t for t, _, _ in plan] == [0, 1, 2]
    expect = {0: 50, 1: 50, 2: 50} if replay_length == "global" else s.task_lengths
    assert {t: L for t, _, L in plan} == expect
    units = s.units(plan)
    for task, count, length in plan:
        ts = units[TIMESTEP][units[TASK] == task]
        # every timestep 0..L-1 exactly `count` times: once per replayed trajectory
        assert torch.equal(torch.bincount(ts, minlength=length), torch.full((length,), count))
    assert torch.unique(units[TRAJECTORY]).numel() == n


def test_windowed_plan_concatenates_windows_to_whole_trajectories():
    s = TDGRStrategy(replay_ratio=0.5, generator_config={"window": 16})
    s.seen_tasks, s.task_lengths = [0], {0: 37}
    plan = s.plan(_steps({1: [10, 37]}))
    units = s.units(plan)
    assert units[TIMESTEP].tolist() == [0, 16, 32] * 2  # window starts 0, 16, 32 of each of the 2 trajectories
    fake = torch.randn(units.shape[0], 16, 39)
    flat = flatten_units(fake, units)
    for k in range(2):
        ts = flat[TIMESTEP][flat[TRAJECTORY] == k]
        assert ts.tolist() == list(range(37))  # concatenated and cut at L
    assert torch.equal(flat[OBS][:16], fake[0])


def test_dgr_and_tdgr_budgets_match_and_dgr_is_unconditioned():
    t, d = TDGRStrategy(), DGRStrategy()
    assert t.generator_cfg.timestep_conditioned and not d.generator_cfg.timestep_conditioned
    for s in (t, d):
        s.seen_tasks, s.task_lengths = [0, 1], {0: 30, 1: 20}
    cur = _steps({2: [25] * 4})
    assert t.units(t.plan(cur)).shape == d.units(d.plan(cur)).shape
    with pytest.raises(ConfigError, match="contradicts"):
        DGRStrategy(generator_config={"timestep_conditioned": True})


# -- end to end ------------------------------------------------------------------------------------------------
# Bucket 2's generation in ~100 chunks, its generator training in 200 steps checkpointed every 10: room for kills.
CHUNK = ("--set", "strategy_options.tdgr.generation_chunk=20",
         "--set", "strategy_options.tdgr.generator_config.steps_per_task=200",
         "--set", "strategy_options.tdgr.generator_ckpt_every=10")


@pytest.fixture(scope="module")
def tdgr_run(cache, tmp_path_factory) -> Path:
    """One uninterrupted two-task t-DGR run, shared by the checks below (and the kill-and-resume reference)."""
    tmp = tmp_path_factory.mktemp("tdgr")
    run = tmp / "run"
    assert fit.main(args(cache, tmp, "tdgr", *CHUNK, "--run-dir", str(run))) == 0
    return run


@pytest.mark.parametrize("strategy", ["tdgr", "dgr", "cril"])
def test_two_task_smoke_run(strategy, cache, tmp_path, request):
    if strategy == "tdgr":
        run = request.getfixturevalue("tdgr_run")
    else:
        run = tmp_path / "run"
        assert fit.main(args(cache, tmp_path, strategy, "--run-dir", str(run))) == 0
    m = json.loads((run / "metrics.json").read_text())
    assert m["strategies"] == [strategy] and len(m["success_matrix"]) == 3
    q = json.loads((run / "replay_quality.json").read_text())
    assert [(r["bucket"], r["task"]) for r in q["records"]] == [(1, 0), (2, 0), (2, 1)]
    assert all(np.isfinite(v) for r in q["records"] for k, v in r.items() if k not in ("bucket", "task", "task_name"))
    assert (run / "replay_quality.png").stat().st_size > 0
    header = (run / "logs" / "csv" / "metrics.csv").read_text().splitlines()[0]
    assert "replay/" in header and "task_1" in header
    assert f"{strategy}/generator/loss" in header  # the generator's training loss goes through the run's loggers
    assert ("cril/dynamics/loss" in header) == (strategy == "cril")
    # bucket 2's replay: n = r|D|/(1-r) = 0.9 * 3 / 0.1 = 27 trajectories of the one past task, L steps each
    replay = load_tensordict(strategy_dir(run) / "bucket-02" / "replay")
    demos = [collect_demonstrations(t, n=3, max_steps=200, seed=0, cache_dir=cache, progress=False) for t in TASKS[:2]]
    L = max(int(d["length"].max()) for d in demos)
    assert (replay[TASK] == 0).all() and torch.unique(replay[TRAJECTORY]).numel() == 27
    if strategy != "dgr":  # t-DGR's and CRIL's trajectories hold every timestep 0..L-1 once
        assert torch.equal(torch.bincount(replay[TIMESTEP], minlength=L), torch.full((L,), 27))
    # t-DGR replays hammer at timesteps its demonstrations never reach: the probe measures what it generates there
    own = int(demos[0]["length"].max())
    past = q["records"][1]
    if strategy == "tdgr" and own < L:
        assert past["beyond_length_steps"] == L - own
        assert np.isfinite(past["beyond_length_energy"]) and np.isfinite(past["last_steps_energy"])
    else:
        assert "beyond_length_energy" not in past
    assert replay.shape[0] == 27 * L
    # labels come from the learner at the bucket start (bucket-01.ckpt), not the one trained on bucket 2
    before = learner_from(run / "checkpoints" / "bucket-01.ckpt")
    after = learner_from(run / "checkpoints" / "last.ckpt")
    labels = replay[ACTION]
    assert torch.allclose(before.act(replay[OBS], replay[TASK]), labels, atol=1e-6)
    assert (after.act(replay[OBS], replay[TASK]) - labels).abs().max() > 1e-3


def test_gan_backbone_runs_end_to_end(cache, tmp_path):
    run = tmp_path / "gan"
    assert fit.main(args(cache, tmp_path, "tdgr", "--generator", "gan", "--run-dir", str(run))) == 0
    q = json.loads((run / "replay_quality.json").read_text())
    assert q["backbone"] == "gan" and [(r["bucket"], r["task"]) for r in q["records"]] == [(1, 0), (2, 0), (2, 1)]
    assert all("diffusion_loss" not in r and np.isfinite(r["energy_distance"]) for r in q["records"])
    header = (run / "logs" / "csv" / "metrics.csv").read_text().splitlines()[0]
    assert "tdgr/generator/critic_loss" in header and "tdgr/generator/generator_loss" in header
    replay = load_tensordict(strategy_dir(run) / "bucket-02" / "replay")
    assert torch.unique(replay[TRAJECTORY]).numel() == 27 and torch.isfinite(replay[OBS]).all()


@pytest.mark.parametrize("strategy", ["tdgr", "dgr", "cril"])
def test_blurry_smoke_run_replays_the_true_tasks_seen(strategy, cache, tmp_path, monkeypatch):
    monkeypatch.setattr(lifelong_run, "benchmark_of", lambda cfg: blurry_benchmark())
    run = tmp_path / "bb"
    assert fit.main(args(cache, tmp_path, strategy, "--benchmark", "bb10", "--run-dir", str(run), tasks=None)) == 0
    m = json.loads((run / "metrics.json").read_text())
    assert m["num_buckets"] == 3 and "forgetting" not in m  # blurry: no task boundaries, success only
    # bucket 3 holds the last third of task 1 and the second half of task 2 (|D| = 2, n = 18); the generator had
    # seen tasks 0, 1 and 2 in buckets 1-2, so each gets 6 replayed trajectories
    replay = load_tensordict(strategy_dir(run) / "bucket-03" / "replay")
    per_task = {t: torch.unique(replay[TRAJECTORY][replay[TASK] == t]).numel() for t in range(3)}
    assert per_task == {0: 6, 1: 6, 2: 6}
    # bucket 3's start pruned bucket 1's generator (and CRIL's dynamics model): only the last two remain
    kept = sorted(p.name for p in strategy_dir(run).glob("*-bucket-*"))
    expected = ["generator-bucket-02.ckpt", "generator-bucket-03.ckpt"]
    if strategy == "cril":
        expected = ["dynamics-bucket-02.pt", "dynamics-bucket-03.pt", *expected]
    assert kept == expected
    q = json.loads((run / "replay_quality.json").read_text())
    assert sorted({r["task"] for r in q["records"] if r["bucket"] == 1}) == [0, 1]
    assert sorted({r["task"] for r in q["records"] if r["bucket"] == 3}) == [0, 1, 2]


class BatchMix(pl.Callback):
    """Counts, per epoch, the batch rows that are replayed states (they match a row of the strategy's replay)."""

    def __init__(self, strategy) -> None:
        self.strategy, self.counts = strategy, {}

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        replay = self.strategy.replay(trainer) if self.strategy.replay_file else None
        known = set() if replay is None else {r.numpy().tobytes() for r in replay[OBS]}
        hits = sum(r.numpy().tobytes() in known for r in batch[OBS])
        got, total = self.counts.get(trainer.current_epoch, (0, 0))
        self.counts[trainer.current_epoch] = (got + hits, total + batch.shape[0])


def test_batches_hold_fraction_r_of_replay(cache, tmp_path):
    cfg = load_config(preset="smoke", strategies=["tdgr"], overrides=[
        f"data.cache_dir={cache}", "trainer.progress_bar=false", "trainer.accelerator=cpu",
        "train.epochs_per_bucket=2", "strategy_options.tdgr.replay_ratio=0.75"])
    cfg.tasks, cfg.benchmark = ["hammer-v3", "push-wall-v3"], "custom"
    run = RunFolder.create(tmp_path / "mix", prefix="")
    run.save_config(to_dict(cfg))
    strategies = lifelong_run.build_strategies(cfg.strategies, cfg.strategy_options)
    stream = lifelong_run.build_stream(cfg, strategies)
    mix = BatchMix(strategies[0])
    lifelong_run.fit_stream(cfg, run=run, stream=stream, strategies=strategies, callbacks=[mix])
    assert mix.counts[0][0] == 0 and mix.counts[1][0] == 0  # bucket 1: nothing to replay yet
    for epoch in (2, 3):  # bucket 2: a quarter real, three quarters replay in every epoch
        got, total = mix.counts[epoch]
        assert abs(got / total - 0.75) < 0.01, (got, total)


# -- resume and refusal -----------------------------------------------------------------------------------------
def _kill_when(cmd: list[str], path_fn, timeout: float = 300) -> None:
    proc = subprocess.Popen([sys.executable, "-m", "lifelong.fit", *cmd], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + timeout
        while not path_fn():
            assert proc.poll() is None, "the run ended before the kill point"
            assert time.time() < deadline
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()


def test_kills_mid_generation_and_mid_generator_training_resume_to_the_same_results(cache, tmp_path, tdgr_run):
    ref, cut = tdgr_run, tmp_path / "cut"
    state = cut / "strategy_state"
    # kill 1: in the middle of bucket 2's generation
    _kill_when([*args(cache, tmp_path, "tdgr", *CHUNK, "--run-dir", str(cut))],
               lambda: any(state.glob("*/bucket-02/replay-chunks/chunk-00005")))
    folders = list(state.glob("*/bucket-02/replay-chunks"))
    assert folders, "the kill came after bucket 2's generation had finished"
    done = list(folders[0].glob("chunk-*"))
    assert 6 <= len(done) < 111  # 27 x 82 states in chunks of 20
    # kill 2: the resumed run, in the middle of bucket 2's generator training
    def train():
        return next(state.glob("*/bucket-02/generator-train/last.ckpt"), None)
    _kill_when(["--resume", str(cut)], lambda: train() is not None)
    assert not (cut / "metrics.json").exists(), "the kill came too late to test anything"
    progress = torch.load(train(), weights_only=False)["train_generator"]
    assert 0 < progress["done"] < progress["steps"], progress
    assert fit.main(["--resume", str(cut)]) == 0
    a, b = (json.loads((r / "metrics.json").read_text()) for r in (ref, cut))
    for m in (a, b):
        m.pop("forward_transfer_reference")  # names each run's own (temporary) reference folder
    assert a == b
    qa, qb = (json.loads((r / "replay_quality.json").read_text()) for r in (ref, cut))
    assert qa == qb
    wa = torch.load(ref / "checkpoints" / "last.ckpt", weights_only=False)["state_dict"]
    wb = torch.load(cut / "checkpoints" / "last.ckpt", weights_only=False)["state_dict"]
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    ra, rb = (load_tensordict(strategy_dir(r) / "bucket-02" / "replay") for r in (ref, cut))
    assert torch.equal(ra[OBS], rb[OBS]) and torch.equal(ra[ACTION], rb[ACTION])


def test_kill_between_a_bucket_start_and_its_first_checkpoint_resumes(cache, tmp_path):
    """Bucket 3's start prunes bucket 2's files while ``last.ckpt`` (bucket 2's end) still names bucket 2's replay."""
    three = "hammer,push-wall,faucet-close"
    ref, cut = tmp_path / "ref", tmp_path / "cut"
    chunk = ("--set", "strategy_options.tdgr.generation_chunk=20")
    assert fit.main(args(cache, tmp_path, "tdgr", *chunk, "--run-dir", str(ref), tasks=three)) == 0
    state = cut / "strategy_state"
    _kill_when(args(cache, tmp_path, "tdgr", *chunk, "--run-dir", str(cut), tasks=three),
               lambda: any(state.glob("*/bucket-03/replay-chunks/chunk-00002")))
    saved = torch.load(cut / "checkpoints" / "last.ckpt", weights_only=False)
    assert saved["epoch"] == 1, "the kill came after bucket 3's first checkpoint"
    assert fit.main(["--resume", str(cut)]) == 0
    a, b = (json.loads((r / "metrics.json").read_text()) for r in (ref, cut))
    for m in (a, b):
        m.pop("forward_transfer_reference")
    assert a == b
    wa = torch.load(ref / "checkpoints" / "last.ckpt", weights_only=False)["state_dict"]
    wb = torch.load(cut / "checkpoints" / "last.ckpt", weights_only=False)["state_dict"]
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


def test_generator_from_another_benchmark_is_refused(cache, tmp_path, capsys, tdgr_run):
    (ckpt,) = list(strategy_dir(tdgr_run).glob("generator-bucket-02.ckpt"))
    # refused, before any training, by a run on other tasks
    code = fit.main(args(cache, tmp_path, "tdgr", "--set", f"strategy_options.tdgr.generator_checkpoint={ckpt}",
                         "--run-dir", str(tmp_path / "other"), tasks="hammer,faucet-close"))
    assert code == 2
    err = capsys.readouterr().err
    assert "generator_checkpoint" in err and "faucet-close" in err
    assert not (tmp_path / "other" / "checkpoints" / "last.ckpt").exists()


def test_generator_of_another_backbone_is_refused(cache, tmp_path, capsys, tdgr_run):
    (ckpt,) = list(strategy_dir(tdgr_run).glob("generator-bucket-02.ckpt"))  # a diffusion generator
    code = fit.main(args(cache, tmp_path, "tdgr", "--generator", "gan", "--set",
                         f"strategy_options.tdgr.generator_checkpoint={ckpt}", "--run-dir", str(tmp_path / "gan")))
    assert code == 2
    err = capsys.readouterr().err
    assert "generator_checkpoint" in err and "backbone='diffusion'" in err and "backbone='gan'" in err


def test_generator_of_another_observation_size_is_refused(cache, tmp_path, capsys):
    from lifelong.generative import Generator, GeneratorConfig

    meta = {"benchmark": "custom", "tasks": ["hammer-v3", "push-wall-v3"], "obs_dim": 10, "strategy": "tdgr"}
    gen = Generator(GeneratorConfig(unet_dim=12, unet_groups=4), obs_dim=10, num_tasks=2, max_timestep=200, meta=meta)
    path = gen.save(tmp_path / "small-obs.ckpt")
    code = fit.main(args(cache, tmp_path, "tdgr", "--set", f"strategy_options.tdgr.generator_checkpoint={path}",
                         "--run-dir", str(tmp_path / "run")))
    assert code == 2
    err = capsys.readouterr().err
    assert "generator_checkpoint" in err and "obs_dim" in err and "39" in err
