"""oEWC, PackNet and L2: the Fisher against a hand computation, frozen weights that never move under Adam,
PackNet's capacity accounting and CW20 slots, BB10-shaped runs, exact resume of strategy state and metrics,
composition refusals, and the ewc penalty in the logged metrics of a real smoke run."""

from __future__ import annotations

import contextlib
import csv
import json
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from tensordict import TensorDict
from test_lifelong_contract import synthetic_demos  # tests/ is on sys.path under pytest

from callbacks.ewc import EWCStrategy, empirical_fisher
from callbacks.l2 import L2Strategy
from callbacks.packnet import PackNetStrategy, capacity_plan
from configs import RunFolder, UsageError
from configs.keys import ACTION, OBS, TASK
from envs.metaworld import BucketPart, get_benchmark
from lifelong.config import load_config
from lifelong.fit import main
from lifelong.learner import Learner
from lifelong.run import build_strategies, fit_stream
from lifelong.strategy import Strategy, check_composition
from lifelong.stream import Stream, StreamBucket

REAL_TASKS = ("hammer-v3", "push-wall-v3", "faucet-close-v3", "push-v3")


def hard_stream(names, epochs: int) -> Stream:
    return Stream(task_names=tuple(names), hard_boundaries=True, buckets=tuple(
        StreamBucket(index=k, parts=(BucketPart(task=k, start=0.0, stop=1.0),), epochs=epochs)
        for k in range(len(names))))


def tiny_config(*, hidden: int = 16, demos: int = 4):
    cfg = load_config(preset="smoke", strategies=["finetune"])
    cfg.data.demos_per_task = demos
    cfg.train.batch_size = 8
    cfg.train.hidden = hidden
    cfg.train.layers = 2
    cfg.train.log_every_n_steps = 1
    cfg.trainer.progress_bar = False
    cfg.trainer.accelerator = "cpu"
    return cfg


def fit(tmp_path: Path, name: str, stream: Stream, strategies, *, cfg=None, demos=None, callbacks=(), ckpt=None):
    cfg = cfg or tiny_config()
    path = tmp_path / name
    run = RunFolder(path) if path.exists() else RunFolder.create(path, prefix="")
    return fit_stream(cfg, run=run, stream=stream, strategies=strategies, callbacks=list(callbacks),
                      demos=demos or synthetic_demos(stream.num_tasks), ckpt_path=ckpt)


# -- oEWC ------------------------------------------------------------------------------------------------------
def linear_learner() -> tuple[Learner, TensorDict]:
    """y = w . [x1, x2, 1] + b: per-sample gradients are 2 r [x1, x2, 1] and 2 r, with r the residual."""
    learner = Learner(num_tasks=1, obs_dim=2, action_dim=1, layers=0, clip_actions=False)
    with torch.no_grad():
        learner.net[0].weight.copy_(torch.tensor([[0.5, -1.0, 0.25]]))
        learner.net[0].bias.fill_(0.1)
    data = TensorDict({OBS: torch.tensor([[1.0, 2.0], [-1.0, 0.5], [3.0, -2.0]]),
                       ACTION: torch.tensor([[0.0], [1.0], [-0.5]]), TASK: torch.zeros(3, dtype=torch.long)},
                      batch_size=[3])
    return learner, data


def test_fisher_is_the_mean_of_per_sample_squared_gradients_by_hand():
    learner, data = linear_learner()
    x = torch.cat([data[OBS], torch.ones(3, 1)], 1)
    r = x @ torch.tensor([0.5, -1.0, 0.25]) + 0.1 - data[ACTION][:, 0]
    by_hand_w = (4 * r[:, None] ** 2 * x ** 2).mean(0)
    by_hand_b = (4 * r ** 2).mean()
    f = empirical_fisher(learner, data, chunk_size=2)  # chunks of 2 and 1: chunking must not matter
    assert torch.allclose(f["net.0.weight"][0], by_hand_w, rtol=1e-5)
    assert torch.allclose(f["net.0.bias"][0], by_hand_b, rtol=1e-5)
    mean_grad_sq = (2 * r[:, None] * x).mean(0) ** 2  # what the reference code's batch-mean square would give
    assert not torch.allclose(f["net.0.weight"][0], mean_grad_sq, rtol=1e-2)


def test_online_fisher_accumulates_with_decay_and_the_penalty_uses_lambda():
    learner, data = linear_learner()
    ewc = EWCStrategy(lam=7.0, gamma=0.5)
    trainer = SimpleNamespace(datamodule=SimpleNamespace(bucket_data=lambda i: data), is_global_zero=False)
    assert ewc.loss_terms(learner, data) == {}  # nothing before the first bucket end
    ewc.on_bucket_end(trainer, learner, 0, None)
    f1 = {k: v.clone() for k, v in ewc.fisher.items()}
    with torch.no_grad():
        learner.net[0].weight.add_(torch.tensor([[0.1, 0.2, -0.3]]))
    moved = {k: p.detach().clone() for k, p in learner.named_parameters()}
    f2 = empirical_fisher(learner, data)
    ewc.on_bucket_end(trainer, learner, 1, None)
    for k, first in f1.items():  # F = gamma * F_1 + F_2: accumulated, not replaced
        assert torch.allclose(ewc.fisher[k], 0.5 * first + f2[k])
        assert torch.equal(ewc.anchor[k], moved[k])  # the anchor moved to the current weights
    with torch.no_grad():
        learner.net[0].weight.add_(torch.tensor([[1.0, 0.0, 0.0]]))
    penalty = ewc.loss_terms(learner, data)["ewc"]
    assert float(penalty) == pytest.approx(7.0 / 2 * float(ewc.fisher["net.0.weight"][0, 0]), rel=1e-5)


def test_l2_pulls_toward_the_last_bucket_end_and_round_trips():
    learner, data = linear_learner()
    l2 = L2Strategy(lam=3.0)
    assert l2.loss_terms(learner, data) == {}
    l2.on_bucket_end(None, learner, 0, None)
    with torch.no_grad():
        learner.net[0].bias.add_(2.0)
    assert float(l2.loss_terms(learner, data)["l2"]) == pytest.approx(3.0 / 2 * 4.0)
    other = L2Strategy(lam=3.0)
    other.load_state_dict(l2.state_dict())
    assert float(other.loss_terms(learner, data)["l2"]) == pytest.approx(6.0)


# -- PackNet: frozen weights, Adam, capacity -------------------------------------------------------------------
class FreezeChecker(Strategy):
    """Listed before PackNet, so it sees the optimizer's result before PackNet writes frozen entries back."""

    name = "freeze-checker"

    def __init__(self, packnet: PackNetStrategy) -> None:
        self.packnet = packnet
        self.checked_steps = 0
        self.frozen_seen = 0
        self.trainable_moved = 0

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self.before = [p.detach().clone() for p, _, _ in self.packnet._masks]

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        opt = trainer.optimizers[0]
        for (p, trainable, _), before in zip(self.packnet._masks, self.before):
            frozen = ~trainable
            assert torch.equal(p.detach()[frozen], before[frozen]), "a frozen weight moved in the optimizer step"
            assert not p.grad[frozen].any(), "a frozen weight kept a gradient"
            for key in ("exp_avg", "exp_avg_sq"):
                assert not opt.state[p][key][frozen].any(), f"Adam's {key} of a frozen weight is not zero"
            self.frozen_seen += int(frozen.sum())
            self.trainable_moved += int((p.detach()[trainable] != before[trainable]).sum())
        self.checked_steps += 1


class CapacityRecorder(Strategy):
    """Listed after PackNet: records its slot counts once each bucket's slot is frozen."""

    name = "capacity-recorder"

    def __init__(self, packnet: PackNetStrategy) -> None:
        self.packnet = packnet
        self.counts: list[dict[str, list[int]]] = []
        self.pruned_zero: list[bool] = []

    def on_bucket_end(self, trainer, learner, bucket_index, bucket):
        self.counts.append(self.packnet.slot_counts())
        weights = PackNetStrategy.prunable(learner)
        self.pruned_zero.append(all(not p.detach()[self.packnet.owner[k] == 0].any() for k, p in weights.items()))


@pytest.fixture(scope="module")
def packnet_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("packnet")
    packnet = PackNetStrategy(prune=0.75, retrain_epochs=1)
    checker, recorder = FreezeChecker(packnet), CapacityRecorder(packnet)
    stream = packnet.adapt_stream(hard_stream([f"t{k}" for k in range(3)], epochs=2))
    cfg = tiny_config()
    _, learner = fit(tmp, "run", stream, [checker, packnet, recorder], cfg=cfg)
    return SimpleNamespace(packnet=packnet, checker=checker, recorder=recorder, learner=learner, stream=stream)


def test_frozen_weights_never_move_across_a_step_with_adam(packnet_run):
    c = packnet_run.checker
    assert c.checked_steps >= 3 * 3 * 5  # every step of every phase was checked (5 batches an epoch)
    assert c.frozen_seen > 0 and c.trainable_moved > 0  # both kinds of weights were present and training moved some


def test_capacity_accounting_after_each_prune(packnet_run):
    p, learner = packnet_run.packnet, packnet_run.learner
    weights = PackNetStrategy.prunable(learner)
    plan = capacity_plan({k: w.numel() for k, w in weights.items()}, 3, 0.75)
    for b, counts in enumerate(packnet_run.recorder.counts):
        for name, w in weights.items():
            owned = counts[name][1:]
            assert owned[: b + 1] == [plan[s][name] for s in range(b + 1)], (b, name)
            assert owned[b + 1 :] == [0] * (2 - b)
            assert counts[name][0] == w.numel() - sum(owned)  # free = total - owned
    assert packnet_run.recorder.pruned_zero == [True, True, True]  # pruned weights are zero at every bucket end
    assert p.task_slot == {0: 1, 1: 2, 2: 3}
    assert p.eval_columns(packnet_run.stream) is None  # distinct tasks: one column per task, as for every strategy


def test_each_task_is_evaluated_with_its_own_mask(packnet_run):
    p, learner = packnet_run.packnet, packnet_run.learner
    w = learner.net[0].weight
    before = w.detach().clone()
    own = p.owner["net.0.weight"]
    with p.eval_context(learner, 0):
        assert not w.detach()[own > 1].any()  # slots 2 and 3 are switched off for task 0
        assert torch.equal(w.detach()[own == 1], before[own == 1])
    assert torch.equal(w.detach(), before)  # restored after the rollouts


def test_capacity_that_runs_out_is_refused_before_training(tmp_path):
    with pytest.raises(ValueError, match=r"layer w \(4 weights\) has no free weight left for slot 5 of 6"):
        capacity_plan({"w": 4}, 6, 0.75)
    packnet = PackNetStrategy(retrain_epochs=1)
    stream = packnet.adapt_stream(Stream.from_benchmark(get_benchmark("cw20"), epochs_per_bucket=1))
    with pytest.raises(ValueError, match=r"net.4.weight \(64 weights\) has no free weight left for slot 14 of 20"):
        fit(tmp_path, "refused", stream, [packnet], cfg=tiny_config(hidden=16))


def test_cw20_packnet_uses_twenty_slots(tmp_path):
    packnet = PackNetStrategy(retrain_epochs=1)
    stream = packnet.adapt_stream(Stream.from_benchmark(get_benchmark("cw20"), epochs_per_bucket=1))
    assert stream.total_epochs == 40
    _, learner = fit(tmp_path, "cw20", stream, [packnet], cfg=tiny_config(hidden=128))
    assert packnet.num_slots == 20
    for name, counts in packnet.slot_counts().items():
        assert all(c > 0 for c in counts[1:]), name  # every one of the 20 slots owns weights in every layer
    assert packnet.task_slot == {k: k + 11 for k in range(10)}  # the second pass: ten new slots
    w, own = learner.net[0].weight, packnet.owner["net.0.weight"]
    with packnet.eval_context(learner, 3):  # task 3 last trained in bucket 14: slots 1..14
        assert not w.detach()[own > 14].any() and w.detach()[own == 14].any()

    # Evaluation with N = 20: one success-matrix column per stream position, each rolled out with its own slots.
    import numpy as np

    from callbacks.evaluation import EvaluationCallback

    seen = []

    class FakePool:
        def evaluate(self, policy, *, tasks, task_ids, episodes, max_steps, seed, shard):
            seen.append((list(task_ids), w.detach().clone()))
            return np.ones((len(tasks), episodes))

    fake_trainer = SimpleNamespace(callbacks=[packnet], global_rank=0, world_size=1)
    cb = EvaluationCallback(stream=stream, episodes=2, max_steps=5, seed=0)
    cb.setup(fake_trainer, learner, "fit")
    assert cb.matrix.shape == (21, 20) and cb.column_names[:2] == ["hammer-v3", "push-wall-v3"]
    assert cb.column_names[10] == "hammer-v3#2"
    cb._get_pool = lambda trainer: FakePool()
    final = w.detach().clone()
    assert cb.evaluate_row(fake_trainer, learner, 20).tolist() == [1.0] * 20
    assert [ids for ids, _ in seen] == [[k % 10] for k in range(20)]
    for position, (_, weights) in enumerate(seen):
        active = (own >= 1) & (own <= position + 1)
        assert torch.equal(weights[active], final[active]) and not weights[~active].any(), position
    assert torch.equal(w.detach(), final)
    cb.matrix = np.linspace(0, 1, 21 * 20).reshape(21, 20)
    m = cb.metrics()
    assert m["num_tasks"] == 20 and len(m["forgetting_per_position"]) == 20
    assert m["forgetting_per_position"][11] == pytest.approx(cb.matrix[12, 11] - cb.matrix[20, 11])


def test_bb10_shaped_runs_complete_for_both_strategies(tmp_path):
    stream = Stream.from_benchmark(get_benchmark("bb10"), epochs_per_bucket=1)
    demos, cfg = synthetic_demos(10, n_traj=6), tiny_config(demos=6)
    packnet, ewc = PackNetStrategy(retrain_epochs=1), EWCStrategy()
    _, learner = fit(tmp_path, "pn", packnet.adapt_stream(stream), [packnet], cfg=cfg, demos=demos)
    assert not packnet.task_specific_eval and packnet.task_slot == {}  # all tasks: the last fixed weights
    assert all(all(c > 0 for c in counts[1:]) for counts in packnet.slot_counts().values())
    assert all(not p.detach()[packnet.owner[k] == 0].any() for k, p in PackNetStrategy.prunable(learner).items())
    fit(tmp_path, "ewc", stream, [ewc], cfg=cfg, demos=demos)
    assert ewc.buckets_folded == 10 and all(torch.isfinite(f).all() and f.sum() > 0 for f in ewc.fisher.values())


# -- resume ----------------------------------------------------------------------------------------------------
class Interrupt(Strategy):
    name = "interrupt"

    def __init__(self, epoch: int | None) -> None:
        self.epoch = epoch

    def on_train_epoch_start(self, trainer, pl_module):
        if self.epoch is not None and trainer.current_epoch == self.epoch:
            raise KeyboardInterrupt  # the closest in-process stand-in for a kill


def _evaluation(stream: Stream, run: Path):
    from callbacks.evaluation import EvaluationCallback

    return EvaluationCallback(stream=stream, episodes=1, max_steps=10, seed=1, workers=1, run_dir=run)


@pytest.mark.parametrize("which, cut_epoch", [("packnet", 11), ("ewc", 9)])
def test_a_run_killed_after_task_3_resumes_to_the_same_state_and_metrics(tmp_path, which, cut_epoch):
    # packnet buckets: 2 training + 2 retraining epochs, so epoch 11 is mid-retraining of task 3 (pruned already);
    # ewc buckets: 3 epochs, so epoch 9 is the first of task 4 (task 3's Fisher folded in the checkpoint).
    def make():
        return PackNetStrategy(retrain_epochs=2) if which == "packnet" else EWCStrategy(lam=100.0)

    base = hard_stream(REAL_TASKS, epochs=2 if which == "packnet" else 3)
    demos = synthetic_demos(4)
    results, weights = {}, {}
    for name, cut in (("ref", None), ("cut", cut_epoch)):
        strategy = make()
        stream = strategy.adapt_stream(base)
        learner = None
        with contextlib.suppress(KeyboardInterrupt, SystemExit):
            _, learner = fit(tmp_path, name, stream, [Interrupt(cut), strategy], demos=demos,
                             callbacks=[_evaluation(stream, tmp_path / name)])
        if cut is not None:
            assert not (tmp_path / name / "metrics.json").exists()
            ckpt = RunFolder(tmp_path / name).last_checkpoint()
            strategy = make()
            stream = strategy.adapt_stream(base)
            _, learner = fit(tmp_path, name, stream, [Interrupt(None), strategy], demos=demos, ckpt=ckpt,
                             callbacks=[_evaluation(stream, tmp_path / name)])
        results[name], weights[name] = strategy.state_dict(), learner.state_dict()
    ref, cut = results["ref"], results["cut"]
    tensors = ("owner",) if which == "packnet" else ("fisher", "anchor")
    for key in tensors:
        assert ref[key].keys() == cut[key].keys()
        assert all(torch.equal(ref[key][k], cut[key][k]) for k in ref[key]), key
    assert {k: v for k, v in ref.items() if k not in tensors} == {k: v for k, v in cut.items() if k not in tensors}
    m_ref, m_cut = (json.loads((tmp_path / n / "metrics.json").read_text()) for n in ("ref", "cut"))
    assert m_ref == m_cut and len(m_ref["success_matrix"]) == 5
    assert all(torch.equal(weights["ref"][k], weights["cut"][k]) for k in weights["ref"])


def test_position_context_defaults_to_the_task_context():
    entered = []

    class Masked(Strategy):
        name = "masked"

        @contextlib.contextmanager
        def eval_context(self, learner, task):
            entered.append(task)
            yield

    with Masked().eval_position_context(None, 3, 13):
        pass
    assert entered == [3]
    assert Masked().eval_columns(Stream.from_benchmark(get_benchmark("cw20"), epochs_per_bucket=1)) is None


# -- composition and the front door ----------------------------------------------------------------------------
def test_conflicting_compositions_are_refused_and_compatible_ones_pass(capsys, tmp_path):
    for pair in (["packnet", "multitask"], ["packnet", "ewc"], ["l2", "packnet"], ["ewc", "multitask"]):
        with pytest.raises(UsageError, match="cannot be composed"):
            build_strategies(pair, {})
    assert [s.name for s in build_strategies(["finetune", "ewc", "l2"], {"ewc": {"lam": 3.0}})] == [
        "finetune", "ewc", "l2"]

    class TDGR(Strategy):  # stands in for callbacks.replay's strategy: only the names matter here
        name = "tdgr"

    check_composition([TDGR(), EWCStrategy()])  # tdgr,ewc: valid
    assert main(["--strategy", "packnet,multitask", "--preset", "smoke", "--run-dir", str(tmp_path / "x")]) == 2
    assert "'packnet' and 'multitask' cannot be composed" in capsys.readouterr().err


def test_ewc_lambda_flag_is_honoured():
    from lifelong.fit import options_config, parse_args

    args = parse_args(["--strategy", "ewc", "--ewc-lambda", "0.5", "--preset", "smoke"])
    cfg = options_config(args, seed=None, replay_ratio=None)
    assert build_strategies(cfg.strategies, cfg.strategy_options)[0].lam == 0.5
    cfg = load_config(preset="paper", strategies=["ewc", "packnet"])
    assert cfg.strategy_options["ewc"]["lam"] == 100.0 and cfg.strategy_options["packnet"]["retrain_epochs"] == 125


def two_task_smoke_run(tmp_path, strategy: str, *extra: str):
    """A hammer, push-wall run of ``strategy`` at smoke sizes (2 epochs a bucket, 1 episode), its folder."""
    from envs.metaworld import collect_demonstrations

    cache = tmp_path / "demos"
    for task in ("hammer", "push-wall"):
        collect_demonstrations(task, n=3, max_steps=200, seed=0, cache_dir=cache, progress=False)
    run = tmp_path / strategy
    assert main(["--strategy", strategy, "--tasks", "hammer,push-wall", "--preset", "smoke", "--accelerator", "cpu",
                 "--set", f"data.cache_dir={cache}", "--set", f"eval.reference_dir={tmp_path / 'ref'}",
                 "--set", "trainer.progress_bar=false", "--set", "train.epochs_per_bucket=2",
                 "--set", "eval.episodes=1", *extra, "--run-dir", str(run)]) == 0
    return run


def test_ewc_smoke_run_logs_its_penalty(tmp_path):
    run = two_task_smoke_run(tmp_path, "ewc")
    with open(run / "logs" / "csv" / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    penalties = [float(r["loss/ewc"]) for r in rows if r.get("loss/ewc")]
    assert penalties and max(penalties) > 0  # bucket 2 trains against bucket 1's Fisher
    for r in rows:
        if r.get("loss/ewc"):
            assert float(r["loss/total"]) == pytest.approx(float(r["loss/bc"]) + float(r["loss/ewc"]), rel=1e-5)
    m = json.loads((run / "metrics.json").read_text())
    assert m["strategies"] == ["ewc"] and m["num_buckets"] == 2


def test_a_cw20_packnet_record_gets_forward_transfer_per_position_from_its_tasks_references(tmp_path):
    """References cached after a PackNet CW20 run: the report fills in forward transfer over its 20 position
    columns, each position taking its task's reference (one-hot of the 10 tasks, as the run's learner has)."""
    import numpy as np

    from configs import to_dict, write_json_atomic
    from lifelong.metrics import metrics_by_columns, position_columns
    from lifelong.report import load_run
    from lifelong.run import config_from_options, reference_path

    cfg = config_from_options(strategy="packnet", benchmark="cw20", preset="smoke", seed=1)
    strategies = build_strategies(cfg.strategies, cfg.strategy_options)
    stream = Stream.from_benchmark(get_benchmark("cw20"), epochs_per_bucket=1)
    columns = position_columns(strategies, stream)
    assert columns is not None and len(columns) == 20 and stream.num_tasks == 10
    matrix = np.random.default_rng(0).uniform(size=(21, 20))
    run = RunFolder.create(tmp_path / "run", prefix="packnet")
    run.save_config(to_dict(cfg))
    written = metrics_by_columns(matrix, stream, columns, None)  # as the run wrote it: no reference then
    write_json_atomic(run.metrics_path, {**written, "success_matrix": matrix.tolist()})
    assert "forward_transfer" not in written
    references = tmp_path / "references"
    cfg.eval.reference_dir = str(references)
    for task in stream.task_names:
        path = reference_path(cfg, task, stream.num_tasks)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"success": 0.5}))
    record = load_run(run.path, reference_dir=references)
    assert record.metrics["forward_transfer"] == pytest.approx(written["forward_transfer_fixed_ref_0.5"])
