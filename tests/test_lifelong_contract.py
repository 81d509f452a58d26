"""The strategy contract on synthetic data (no simulator): loss terms, batch sources, bucket and task events
(including across an interrupted and resumed fit), composition conflicts, stream positions."""

from __future__ import annotations

import contextlib
import csv
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from configs import RunFolder, UsageError
from configs.keys import ACTION, OBS, TASK, TIMESTEP, TRAJECTORY
from envs.metaworld import BucketPart, get_benchmark
from lifelong.config import LifelongConfig, load_config
from lifelong.data import BatchSource, EpochBatches
from lifelong.run import build_strategies, fit_stream
from lifelong.strategy import Strategy, check_composition
from lifelong.stream import Stream, StreamBucket


def synthetic_demos(num_tasks: int, *, n_traj: int = 4, length: int = 10) -> dict[int, TensorDict]:
    out = {}
    for k in range(num_tasks):
        g = torch.Generator().manual_seed(k)
        n = n_traj * length
        out[k] = TensorDict({
            OBS: torch.randn(n, 39, generator=g), ACTION: torch.rand(n, 4, generator=g) * 2 - 1,
            TIMESTEP: torch.arange(n) % length, TRAJECTORY: torch.arange(n) // length,
        }, batch_size=[n])
    return out


def hard_stream(num_tasks: int, epochs: int) -> Stream:
    return Stream(task_names=tuple(f"t{k}" for k in range(num_tasks)), hard_boundaries=True, buckets=tuple(
        StreamBucket(index=k, parts=(BucketPart(task=k, start=0.0, stop=1.0),), epochs=epochs)
        for k in range(num_tasks)))


def small_config(**train) -> LifelongConfig:
    cfg = load_config(preset="smoke", strategies=["finetune"])
    cfg.data.demos_per_task = 4
    cfg.train.batch_size = 8
    cfg.train.hidden = 16
    cfg.train.layers = 2
    cfg.train.log_every_n_steps = 1
    cfg.trainer.progress_bar = False
    cfg.trainer.accelerator = "cpu"
    for k, v in train.items():
        setattr(cfg.train, k, v)
    return cfg


class Recorder(Strategy):
    """Records every event it receives into a shared list (which survives a simulated kill)."""

    name = "recorder"

    def __init__(self, log: list, *, fail_at_epoch: int | None = None) -> None:
        self.events = log
        self.fail_at_epoch = fail_at_epoch

    def on_bucket_start(self, trainer, learner, bucket_index, bucket):
        self.events.append(("bucket_start", bucket_index))

    def on_bucket_end(self, trainer, learner, bucket_index, bucket):
        self.events.append(("bucket_end", bucket_index))

    def on_task_start(self, trainer, learner, task, bucket_index):
        self.events.append(("task_start", task))

    def on_task_end(self, trainer, learner, task, bucket_index):
        self.events.append(("task_end", task))

    def on_train_epoch_start(self, trainer, pl_module):
        if self.fail_at_epoch is not None and trainer.current_epoch == self.fail_at_epoch:
            raise KeyboardInterrupt  # the closest in-process stand-in for a kill


class ToyPenalty(Strategy):
    name = "toy"

    def loss_terms(self, learner, batch):
        return {"toy": 0.5 + 0.0 * learner.net[0].weight.sum()}


def _fit(tmp_path: Path, name: str, stream: Stream, strategies, cfg=None, ckpt=None, demos=None):
    cfg = cfg or small_config()
    run = RunFolder(tmp_path / name) if (tmp_path / name).exists() else RunFolder.create(tmp_path / name, prefix="")
    return fit_stream(cfg, run=run, stream=stream, strategies=strategies, demos=demos or synthetic_demos(3),
                      ckpt_path=ckpt)


def test_bucket_and_task_events_fire_once_in_order(tmp_path):
    log: list = []
    _fit(tmp_path, "run", hard_stream(3, 2), [Recorder(log)])
    expected = []
    for b in range(3):
        expected += [("bucket_start", b), ("task_start", b), ("task_end", b), ("bucket_end", b)]
    assert log == expected
    assert sorted(p.name for p in (tmp_path / "run" / "checkpoints").iterdir()) == [
        "bucket-01.ckpt", "bucket-02.ckpt", "bucket-03.ckpt", "last.ckpt", "last.prev.ckpt"]


def test_task_events_do_not_fire_on_a_blurry_stream(tmp_path):
    bench = get_benchmark("bb10")
    stream = Stream.from_benchmark(bench, epochs_per_bucket=1)
    stream = stream.replace(buckets=stream.buckets[:3])  # the first three BB10 buckets
    log: list = []
    cfg = small_config()
    cfg.data.demos_per_task = 4
    _fit(tmp_path, "run", stream, [Recorder(log)], cfg=cfg, demos=synthetic_demos(10))
    assert log == [("bucket_start", 0), ("bucket_end", 0), ("bucket_start", 1), ("bucket_end", 1),
                   ("bucket_start", 2), ("bucket_end", 2)]


def test_events_fire_once_across_an_interrupted_fit_and_weights_match(tmp_path):
    stream = hard_stream(3, 2)
    # Uninterrupted reference.
    ref_log: list = []
    _, ref = _fit(tmp_path, "ref", stream, [Recorder(ref_log)])
    # Interrupted in the middle of bucket 2 (epoch 3 is its second epoch), then resumed from last.ckpt.
    log: list = []
    with contextlib.suppress(KeyboardInterrupt, SystemExit):
        _fit(tmp_path, "cut", stream, [Recorder(log, fail_at_epoch=3)])
    assert log[-1] == ("task_start", 1)
    ckpt = RunFolder(tmp_path / "cut").last_checkpoint()
    assert ckpt is not None
    _, resumed = _fit(tmp_path, "cut", stream, [Recorder(log)], ckpt=ckpt)
    assert log == ref_log  # bucket 2's start did not fire twice, every end fired once
    for (k, a), (_, b) in zip(ref.state_dict().items(), resumed.state_dict().items()):
        assert torch.equal(a, b), k


class OptimizerProbe(Strategy):
    """Records, at every bucket start, how many parameters have optimiser state and the largest first moment."""

    name = "probe"

    def __init__(self) -> None:
        self.seen: list[tuple[int, float]] = []

    def on_bucket_start(self, trainer, learner, bucket_index, bucket):
        state = trainer.optimizers[0].state
        peak = max((float(s["exp_avg"].abs().max()) for s in state.values()), default=0.0)
        self.seen.append((len(state), peak))


@pytest.mark.parametrize("reset", [False, True])
def test_reset_optimizer_clears_adams_moments_at_every_later_bucket_start(tmp_path, reset):
    probe = OptimizerProbe()
    trainer, learner = _fit(tmp_path, "run", hard_stream(3, 1), [probe], cfg=small_config(reset_optimizer=reset))
    n_params = len(list(learner.parameters()))
    assert probe.seen[0] == (0, 0.0)  # nothing has stepped before the first bucket
    if reset:
        assert probe.seen[1:] == [(0, 0.0), (0, 0.0)]
    else:
        assert [n for n, _ in probe.seen[1:]] == [n_params, n_params]
        assert all(peak > 0 for _, peak in probe.seen[1:])
    # Training went on after each reset: every parameter has state again at the end.
    assert len(trainer.optimizers[0].state) == n_params


def test_loss_terms_are_added_and_logged_by_name(tmp_path):
    stream = hard_stream(1, 1)
    trainer, learner = _fit(tmp_path, "run", stream, [ToyPenalty()])
    rows = list(csv.DictReader(open(tmp_path / "run" / "logs" / "csv" / "metrics.csv")))
    rows = [r for r in rows if r.get("loss/toy")]
    assert rows, "loss/toy was not logged"
    for r in rows:
        assert float(r["loss/toy"]) == pytest.approx(0.5)
        assert float(r["loss/total"]) == pytest.approx(float(r["loss/bc"]) + 0.5, rel=1e-5)


def _source(n: int, task: int) -> BatchSource:
    td = TensorDict({OBS: torch.zeros(n, 39), ACTION: torch.zeros(n, 4), TASK: torch.full((n,), task)},
                    batch_size=[n])
    return BatchSource.from_tensordict(td, weight=0.75)


def test_batch_source_mixes_at_the_stated_proportion():
    current = TensorDict({OBS: torch.zeros(100, 39), ACTION: torch.zeros(100, 4),
                          TASK: torch.zeros(100, dtype=torch.long)}, batch_size=[100])
    batches = list(EpochBatches(current, {"replay": _source(50, 7)}, batch_size=32, seed=0))
    total = sum(b.shape[0] for b in batches)
    replay = sum(int((b[TASK] == 7).sum()) for b in batches)
    assert sum(int((b[TASK] == 0).sum()) for b in batches) == 100  # one pass over the current bucket
    assert replay / total == pytest.approx(0.75, abs=0.01)
    assert all(abs(int((b[TASK] == 7).sum()) - 24) <= 1 for b in batches)  # fixed share in every batch


def test_ddp_ranks_get_disjoint_equal_shards():
    current = TensorDict({OBS: torch.arange(90.0)[:, None].expand(90, 39), ACTION: torch.zeros(90, 4),
                          TASK: torch.zeros(90, dtype=torch.long)}, batch_size=[90])
    ranks = [list(EpochBatches(current, {}, batch_size=8, seed=3, rank=r, world_size=2)) for r in range(2)]
    assert len(ranks[0]) == len(ranks[1])
    seen = torch.cat([b[OBS][:, 0] for r in ranks for b in r])
    assert set(seen.long().tolist()) == set(range(90))


def test_composition_conflicts_and_unknown_names_are_refused():
    with pytest.raises(UsageError, match="accepted: finetune, multitask"):
        build_strategies(["nope"], {})
    with pytest.raises(UsageError, match="named twice"):
        build_strategies(["finetune", "finetune"], {})

    class Packish(Strategy):
        name = "packnet"

    multitask = build_strategies(["multitask"], {})[0]
    with pytest.raises(ValueError, match="conflict"):
        check_composition([Packish(), multitask])


def test_stream_positions_and_multitask_single_bucket():
    s = Stream.from_benchmark(get_benchmark("cw20"), epochs_per_bucket=3)
    assert s.total_epochs == 60 and s.position(0) == (0, 0) and s.position(59) == (19, 2)
    assert s.bucket_tasks == list(range(10)) * 2
    merged = build_strategies(["multitask"], {})[0].adapt_stream(s)
    assert merged.num_buckets == 1 and not merged.hard_boundaries and merged.bucket_tasks is None
    assert merged.buckets[0].tasks == tuple(range(10)) and merged.buckets[0].epochs == 3


def test_forward_transfer_uses_the_cached_single_task_reference(tmp_path):
    import json

    import numpy as np

    from callbacks.evaluation import EvaluationCallback
    from lifelong.run import load_reference, reference_path

    cfg = small_config()
    cfg.eval.reference_dir = str(tmp_path)
    names = ("hammer-v3", "push-wall-v3")
    ref, note = load_reference(cfg, names)
    assert ref is None and "python -m lifelong.reference" in note
    for name, rate in zip(names, (0.8, 0.6)):
        path = reference_path(cfg, name, len(names))
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"success": rate}))
    ref, _ = load_reference(cfg, names)
    assert ref == [0.8, 0.6]
    other = small_config(lr=0.5)
    other.eval.reference_dir = str(tmp_path)
    assert load_reference(other, names)[0] is None  # a different preset size is a different reference
    same = small_config(log_every_n_steps=7, reset_optimizer=True)  # neither changes a one-task run
    same.eval.reference_dir = str(tmp_path)
    assert load_reference(same, names)[0] == [0.8, 0.6]

    stream = hard_stream(2, 1).replace(task_names=names)
    cb = EvaluationCallback(stream=stream, episodes=2, max_steps=10, seed=1, reference=ref)
    cb.matrix = np.array([[0.0, 0.0], [1.0, 0.5], [0.5, 1.0]])
    m = cb.metrics()
    # FT_i = (D_i - D_ref) / (1 - D_ref), D_i = (s_i(i) + s_i(i-1)) / 2, D_ref = s_ref / 2
    ft = [((1.0 + 0.0) / 2 - 0.4) / 0.6, ((1.0 + 0.5) / 2 - 0.3) / 0.7]
    assert m["forward_transfer"] == pytest.approx(sum(ft) / 2)
    assert m["forgetting"] == pytest.approx(((1.0 - 0.5) + (1.0 - 1.0)) / 2)


class BucketReplay(Strategy):
    """At each bucket start, offers a replay source (task id 99) that must be in the bucket's very first batch."""

    name = "bucket-replay"

    def __init__(self) -> None:
        self.source = None
        self.first_batches: list = []

    def on_bucket_start(self, trainer, learner, bucket_index, bucket):
        td = TensorDict({OBS: torch.zeros(20, 39), ACTION: torch.zeros(20, 4),
                         TASK: torch.full((20,), 2, dtype=torch.long)}, batch_size=[20])
        self.source = BatchSource.from_tensordict(td, weight=0.5)
        self.pending = True

    def batch_sources(self, learner):
        return {"replay": self.source} if self.source is not None else {}

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if self.pending:
            self.first_batches.append(batch[TASK].tolist())
            self.pending = False


def test_a_source_offered_at_bucket_start_is_in_the_first_batch_of_the_bucket(tmp_path):
    s = BucketReplay()
    stream = hard_stream(3, 2)
    _fit(tmp_path, "run", stream.replace(buckets=stream.buckets[:2]), [s])  # task 2 is never a bucket
    assert len(s.first_batches) == 2
    for ids in s.first_batches:
        assert ids.count(2) == len(ids) // 2


def test_task_specific_eval_enters_each_tasks_context(monkeypatch):
    import numpy as np

    from callbacks.evaluation import EvaluationCallback

    entered: list = []

    class Masked(Strategy):
        name = "masked"
        task_specific_eval = True

        @contextlib.contextmanager
        def eval_context(self, learner, task):
            entered.append(("enter", task))
            yield
            entered.append(("exit", task))

    class FakePool:
        def evaluate(self, policy, *, tasks, task_ids, episodes, max_steps, seed, shard):
            entered.append(("rollout", list(task_ids)))
            return np.ones((len(tasks), episodes))

    class FakeTrainer:
        callbacks = [Masked()]
        global_rank, world_size = 0, 1

    cb = EvaluationCallback(stream=hard_stream(2, 1), episodes=3, max_steps=5, seed=0)
    monkeypatch.setattr(cb, "_get_pool", lambda trainer: FakePool())
    from lifelong.learner import Learner

    row = cb.evaluate_row(FakeTrainer(), Learner(num_tasks=2, hidden=4, layers=1), 1)
    assert row.tolist() == [1.0, 1.0]
    assert entered == [("enter", 0), ("rollout", [0]), ("exit", 0), ("enter", 1), ("rollout", [1]), ("exit", 1)]


def test_first_bucket_normaliser_is_frozen_and_checkpointed(tmp_path):
    from lifelong.learner import Learner

    learner = Learner(num_tasks=2, hidden=4, layers=1, observation_norm="first_bucket")
    obs = torch.randn(100, 39) * 3 + 1
    learner.fit_normaliser(obs)
    learner.fit_normaliser(obs * 10)  # frozen after the first bucket
    assert torch.allclose(learner.obs_mean, obs.mean(0)) and bool(learner.norm_fitted)
    assert {"obs_mean", "obs_std", "norm_fitted"} <= set(learner.state_dict())
    raw = Learner(num_tasks=2, hidden=4, layers=1)
    raw.fit_normaliser(obs)
    assert torch.equal(raw.obs_mean, torch.zeros(39))  # "none": raw observations


def test_large_strategy_state_round_trips_beside_the_checkpoint(tmp_path):
    from lifelong.data import load_tensordict, save_tensordict

    td = synthetic_demos(1)[0]
    path = save_tensordict(td, tmp_path / "replay-bucket-01")
    save_tensordict(td, path)  # overwriting is atomic too
    back = load_tensordict(path)
    assert (back == td).all()


def test_reference_cache_follows_longhorizon_cache_unless_a_dir_is_set(tmp_path, monkeypatch):
    from lifelong.run import reference_root

    cfg = small_config()
    monkeypatch.setenv("LONGHORIZON_CACHE", str(tmp_path / "cache"))
    assert reference_root(cfg) == tmp_path / "cache" / "reference"  # beside $LONGHORIZON_CACHE/demos
    monkeypatch.delenv("LONGHORIZON_CACHE")
    assert reference_root(cfg) == Path.home() / ".cache" / "longhorizon" / "reference"
    cfg.eval.reference_dir = str(tmp_path / "mine")
    monkeypatch.setenv("LONGHORIZON_CACHE", str(tmp_path / "cache"))
    assert reference_root(cfg) == tmp_path / "mine"
