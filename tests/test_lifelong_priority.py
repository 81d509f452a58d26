"""Prioritised generative replay: the budget dealt out by the learner's drift per past task (weights add up to the
budget and follow the signal), bad options named, and a three-task t-DGR smoke run that records its weights."""

from __future__ import annotations

import json

import pytest
import torch
from tensordict import TensorDict

from callbacks.replay import priority
from callbacks.replay.budget import replay_count
from callbacks.replay.tdgr import TDGRStrategy
from configs import ConfigError
from configs.keys import ACTION, OBS, TASK
from lifelong import fit
from tests.test_lifelong_replay import _steps, args, cache  # noqa: F401 - the demonstration cache fixture


def test_weights_follow_the_signal_and_counts_add_up_to_the_budget():
    drift = {0: 0.0, 1: 0.2, 2: 0.4, 3: 0.4}
    w = priority.priority_weights(drift, 1.0)
    assert abs(sum(w.values()) - 1.0) < 1e-12
    assert w[0] < w[1] < w[2] == w[3]  # more drift, more weight; equal drift, equal weight
    flat = priority.priority_weights(drift, 100.0)
    assert max(flat.values()) - min(flat.values()) < 0.01  # a high temperature: nearly even
    sharp = priority.priority_weights(drift, 0.1)
    assert sharp[2] + sharp[3] > 0.99
    assert priority.priority_weights({0: 0.0, 1: 0.0}, 1.0) == {0: 0.5, 1: 0.5}  # nothing drifted: even
    for n in (0, 1, 7, 900, 901):
        counts = priority.allocate(n, w)
        assert sum(counts.values()) == n
        assert counts[0] <= counts[1] <= counts[2]
        assert all(abs(counts[t] - n * w[t]) < 1 for t in w)  # within one of the exact share
    assert priority.allocate(9, {0: 1, 1: 1, 2: 1}) == {0: 3, 1: 3, 2: 3}


def test_drift_is_the_learners_squared_distance_to_the_probes_labels():
    probes = {t: TensorDict({OBS: torch.zeros(5, 3), TASK: torch.full((5,), t), ACTION: torch.full((5, 2), 0.5 * t)},
                            batch_size=[5]) for t in (0, 1, 2)}
    act = lambda obs, task: torch.zeros(len(obs), 2)  # noqa: E731 - a policy that now outputs 0 everywhere
    assert priority.drift(act, probes) == {0: 0.0, 1: 0.5, 2: 2.0}
    packed = priority.unpack(priority.pack(probes))
    assert all(torch.equal(packed[t][ACTION], probes[t][ACTION]) for t in probes)


def test_a_weighted_plan_keeps_the_budget_and_the_uniform_plan_is_the_thesis():
    s = TDGRStrategy(replay_ratio=0.75, generator_config={"window": 1})
    s.seen_tasks, s.task_lengths = [0, 1, 2], {0: 40, 1: 25, 2: 33}
    current = _steps({3: [20, 50, 30, 10, 45]})
    n = replay_count(5, 0.75)
    assert [c for _, c, _ in s.plan(current)] == [5, 5, 5]
    weighted = s.plan(current, {0: 0.6, 1: 0.3, 2: 0.1})  # 9, 4.5, 1.5: the tie of remainders to task 1
    assert [c for _, c, _ in weighted] == [9, 5, 1] and sum(c for _, c, _ in weighted) == n


@pytest.mark.parametrize("options, message", [
    ({"priority": "loss"}, "priority must be one of uniform, drift, got 'loss'"),
    ({"priority": "drift", "priority_temperature": 0}, "priority_temperature must be a positive number, got 0"),
    ({"priority_states": 0}, "priority_states must be a positive integer, got 0")])
def test_bad_priority_options_are_named(options, message):
    with pytest.raises(ConfigError, match=message):
        TDGRStrategy(**options)


def test_drift_priority_smoke_run_records_weights_that_deal_out_the_budget(cache, tmp_path):  # noqa: F811
    run = tmp_path / "run"
    argv = args(cache, tmp_path, "tdgr", "--run-dir", str(run), "--set", "strategy_options.tdgr.priority=drift",
                "--set", "strategy_options.tdgr.priority_states=64", tasks="hammer,push-wall,faucet-close")
    assert fit.main(argv) == 0
    record = json.loads((run / "replay_priority.json").read_text())
    assert record["priority"] == "drift" and [b["bucket"] for b in record["buckets"]] == [2, 3]
    second, third = record["buckets"]
    assert list(second["weights"]) == ["hammer-v3"] and second["weights"]["hammer-v3"] == 1.0
    assert second["drift"]["hammer-v3"] == 0.0  # the learner has not changed since it learned hammer
    assert set(third["weights"]) == {"hammer-v3", "push-wall-v3"}
    assert abs(sum(third["weights"].values()) - 1.0) < 1e-9
    # push-wall was just learned (no drift yet); hammer has drifted over push-wall's bucket
    assert third["drift"]["push-wall-v3"] == 0.0 < third["drift"]["hammer-v3"]
    assert third["trajectories"]["hammer-v3"] >= third["trajectories"]["push-wall-v3"]
    budget = replay_count(3, 0.9)  # smoke: 3 demonstrations per task, r = 0.9
    assert sum(second["trajectories"].values()) == sum(third["trajectories"].values()) == budget
    probes = sorted(p.name for p in next((run / "strategy_state").iterdir()).glob("priority-bucket-*.pt"))
    # bucket 1's probes were pruned at bucket 3's start with its other files; the last two stay, as generators do
    assert probes == ["priority-bucket-02.pt", "priority-bucket-03.pt"]
    log = (run / "logs" / "csv" / "metrics.csv").read_text().splitlines()[0]
    assert "tdgr/priority/hammer-v3" in log
