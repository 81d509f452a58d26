"""The thesis' claims as data: a table's ``claims:`` checked by the report on the runs' own metrics."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from configs import UsageError
from experiments.__main__ import main
from experiments.claims import evaluate, parse_claims, sentence
from experiments.report import learned_value
from experiments.state import record_dir
from experiments.table import load_table

TABLE = """
table: toy-claims
chapter: lifelong
axes:
  strategy: [finetune, packnet, tdgr]
  benchmark: [bb10]
metrics: [average_success, forgetting]
reference: {strategy: tdgr}
seeds: {small: [1, 2, 3]}
claims:
  - {claim: "t-DGR above Finetune", above: [{strategy: tdgr}, {strategy: finetune}]}
  - {claim: "Finetune above t-DGR", above: [{strategy: finetune}, {strategy: tdgr}]}
  - {claim: "PackNet forgets nothing", metric: forgetting, near: [{strategy: packnet}, 0], within: 5}
  - {claim: "Finetune forgets nothing", metric: forgetting, near: [{strategy: finetune}, 0], within: 5}
  - {claim: "PackNet's second half learns less", above: [{strategy: packnet, metric: "learned:1/2"},
                                                          {strategy: packnet, metric: "learned:2/2"}]}
  - {claim: "PackNet below its CW10 record", above: [{strategy: packnet, table: cw10}, {strategy: packnet}]}
  - {claim: "t-DGR above 50%", above: [{strategy: tdgr}, 50]}
  - {claim: "Finetune at least t-DGR", at_least: [{strategy: finetune}, {strategy: tdgr}]}
  - {claim: "t-DGR at least Finetune", at_least: [{strategy: tdgr}, {strategy: finetune}]}
  - {claim: "t-DGR forgets less than Finetune", metric: forgetting, below: [{strategy: tdgr}, {strategy: finetune}]}
  - {claim: "Finetune forgets less than t-DGR", metric: forgetting, below: [{strategy: finetune}, {strategy: tdgr}]}
"""


def _metrics(success: float, forgetting: float, learned: tuple[float, float] = (0.5, 0.5)) -> dict:
    # four buckets of four tasks: s_i(i) is the first half's value for buckets 1-2, the second half's for 3-4
    m = [[0.0] * 4] + [[0.0] * 4 for _ in range(4)]
    for b in range(4):
        m[b + 1][b] = learned[0] if b < 2 else learned[1]
    return {"average_success": success, "forgetting": forgetting, "success_matrix": m, "bucket_tasks": [0, 1, 2, 3]}


def _record(records: Path, table, strategy: str, seed: int, metrics: dict) -> None:
    spec = next(s for s in table.runs("small") if s.method == strategy and s.seed == seed)
    folder = record_dir(records, spec)
    folder.mkdir(parents=True)
    (folder / "metrics.json").write_text(json.dumps(metrics))


def test_the_report_says_which_claims_hold_with_the_numbers(tmp_path, capsys):
    path = tmp_path / "toy-claims.yaml"
    path.write_text(TABLE)
    table, records = load_table(path), tmp_path / "records"
    for seed, (tdgr, ft) in enumerate([(0.70, 0.10), (0.72, 0.14), (0.68, 0.12)], start=1):
        _record(records, table, "tdgr", seed, _metrics(tdgr, 0.10))
        _record(records, table, "finetune", seed, _metrics(ft, 0.75 + 0.01 * seed))
    for seed in (1, 2):  # two PackNet seeds; its second half of the stream learns far less
        _record(records, table, "packnet", seed, _metrics(0.40, 0.01 * seed, learned=(0.9 - 0.02 * seed, 0.3)))
    out = tmp_path / "report"
    assert main(["report", str(path), "--preset", "small", "--records", str(records),
                 "--run-root", str(tmp_path / "runs"), "--out", str(out)]) == 0
    claims = {c["claim"]: c for c in json.loads((out / "report.json").read_text())["claims"]}
    assert claims["t-DGR above Finetune"]["verdict"] == "holds"
    assert claims["t-DGR above Finetune"]["means"] == pytest.approx([0.70, 0.12])
    assert claims["t-DGR above Finetune"]["p"] < 0.01
    assert claims["Finetune above t-DGR"]["verdict"] == "does not hold"
    assert claims["t-DGR above 50%"]["verdict"] == "holds" and claims["t-DGR above 50%"]["p"] is None
    assert claims["Finetune at least t-DGR"]["verdict"] == "does not hold"
    assert claims["t-DGR at least Finetune"]["verdict"] == "holds"
    assert claims["PackNet forgets nothing"]["verdict"] == "holds"
    assert claims["t-DGR forgets less than Finetune"]["verdict"] == "holds"
    assert claims["t-DGR forgets less than Finetune"]["means"] == pytest.approx([0.10, 0.77])
    assert claims["Finetune forgets less than t-DGR"]["verdict"] == "does not hold"
    assert claims["Finetune forgets nothing"]["verdict"] == "does not hold"
    assert claims["PackNet's second half learns less"]["means"] == pytest.approx([0.87, 0.30])
    assert claims["PackNet's second half learns less"]["verdict"] == "holds"
    # the other table's cell is read from its runs at the same preset: none in these records yet
    assert claims["PackNet below its CW10 record"]["verdict"] == "not measured yet"
    text = (out / "report.md").read_text()
    assert "- t-DGR above Finetune: **holds** (70.0 against 12.0, p = " in text
    assert "Finetune forgets nothing: **does not hold** (77.0 against 0.0; seeds 3)" in text
    for seed in (1, 2):
        _record(records, load_table("cw10"), "packnet", seed, _metrics(0.80 + 0.01 * seed, 0.0))
    assert main(["report", str(path), "--preset", "small", "--records", str(records),
                 "--run-root", str(tmp_path / "runs"), "--out", str(out)]) == 0
    claims = {c["claim"]: c for c in json.loads((out / "report.json").read_text())["claims"]}
    assert claims["PackNet below its CW10 record"]["means"] == pytest.approx([0.815, 0.40])
    assert main(["report", str(path), "--preset", "small", "--records", str(records), "--only", "strategy=tdgr",
                 "--run-root", str(tmp_path / "runs"), "--out", str(out)]) == 0  # Finetune's row left out
    claims = {c["claim"]: c for c in json.loads((out / "report.json").read_text())["claims"]}
    assert claims["t-DGR above Finetune"]["verdict"] == "not in the runs selected (--only, --seeds)"
    assert claims["t-DGR above 50%"]["verdict"] == "holds"


def test_two_metrics_of_one_row_are_compared_paired_by_seed_and_two_rows_by_welch():
    axes = {"strategy": ["packnet", "tdgr"]}
    claims = parse_claims([
        {"claim": "pass 1 above pass 2", "above": [{"strategy": "packnet", "metric": "learned:1/2"},
                                                   {"strategy": "packnet", "metric": "learned:2/2"}]},
        {"claim": "t-DGR above PackNet", "above": [{"strategy": "tdgr"}, {"strategy": "packnet"}]},
    ], where="t", metrics=["average_success"], axes=axes)
    # seeds far apart, each seed's second pass a little lower: only pairing by seed sees it
    values = {("packnet", "learned:1/2"): {"1": 0.2, "2": 0.5, "3": 0.8},
              ("packnet", "learned:2/2"): {"3": 0.76, "1": 0.15, "2": 0.44},  # another order: paired by seed
              ("tdgr", "average_success"): {"1": 0.25, "2": 0.55, "3": 0.85},
              ("packnet", "average_success"): {"1": 0.2, "2": 0.5, "3": 0.8}}
    pass_, rows = evaluate(claims, "t", lambda side: values[(side.axes["strategy"], side.metric)])
    assert pass_["test"] == "paired" and pass_["p"] == pytest.approx(0.0131, abs=1e-4)
    assert pass_["verdict"] == "holds" and "p = 0.013 paired" in sentence(pass_)
    assert rows["test"] == "welch" and rows["verdict"] == "holds in the means only" and rows["p"] > 0.5
    values[("packnet", "learned:2/2")] = {"1": 0.15}  # one seed in common: no test, the means only
    pass_, _ = evaluate(claims, "t", lambda side: values[(side.axes["strategy"], side.metric)])
    assert pass_["p"] is None and pass_["verdict"] == "holds in the means only"


def test_learned_parts_follow_the_columns_each_bucket_trained():
    m = {"success_matrix": [[0, 0], [0.8, 0], [0.6, 0.4], [0.2, 0.5], [0.1, 0.9]], "forgetting": 0.3}
    assert learned_value(m, "learned:1/2") == pytest.approx((0.8 + 0.4) / 2)  # CW20-like: buckets cycle the columns
    assert learned_value(m, "learned:2/2") == pytest.approx((0.2 + 0.9) / 2)
    assert learned_value({**m, "bucket_tasks": [1, 0, 1, 0]}, "learned:1/1") == pytest.approx((0 + 0.6 + 0.5 + 0.1) / 4)
    assert learned_value({**m, "forgetting": None}, "learned:1/2") is None  # a blurry stream has no own task
    assert learned_value(m, "learned:3/2") is None


@pytest.mark.parametrize("claim, message", [
    ('{claim: "x", above: [{strategy: tdgr}]}', "above takes two sides"),
    ('{claim: "x", above: [{strategy: tdgr}, {strategy: dgr}], near: [{strategy: tdgr}, 0]}', "exactly one of"),
    ('{claim: "x", near: [{strategy: tdgr}, 0]}', "near needs within"),
    ('{claim: "x", above: [{method: tdgr}, {strategy: dgr}]}', "'method' is not an axis"),
    ('{claim: "x", above: [0, {strategy: tdgr}]}', "a number can only be the second side"),
    ('{claim: "x", at_least: [{strategy: tdgr}, {strategy: dgr}], within: 3}', "within goes with near"),
    ('{claim: "x", abov: [{strategy: tdgr}, {strategy: dgr}]}', "unknown key 'abov'"),
])
def test_a_malformed_claim_is_refused_naming_it(tmp_path, claim, message):
    path = tmp_path / "bad.yaml"
    path.write_text(TABLE.split("claims:")[0] + f"claims:\n  - {claim}\n")
    with pytest.raises(UsageError, match=message):
        load_table(path)


def test_every_tables_claims_name_cells_that_exist():
    from experiments.table import _text as text
    from experiments.table import table_names

    for name in table_names():
        table = load_table(name)
        for claim in table.claims:
            for side in claim.sides:
                if side.value is not None:
                    continue
                target = load_table(side.table) if side.table else table
                for k, v in side.axes.items():
                    assert k in target.axes and text(v) in [text(x) for x in target.axes[k]], (name, claim.text)
                assert side.metric in target.metrics or side.metric.startswith("learned:"), (name, claim.text)
    assert all(load_table(n).claims for n in ("cw10", "bb10", "cw20", "ltmb", "memory-gym"))


def test_a_metric_the_finished_runs_do_not_define_reads_n_a_and_a_missing_evaluation_not_measured():
    from experiments.report import _cell

    row = {"metrics": {m: {"n": 0} for m in ("forgetting", "forward_transfer", "success_final")},
           "runs": {1: {"state": "done"}, 2: {"state": "done"}}}
    assert _cell(row, "forgetting") == "n/a"  # Multitask: no task boundaries, so no forgetting
    assert _cell(row, "forward_transfer") == "n/a"
    assert _cell(row, "success_final") == "not measured"  # records from before the final weights were evaluated
    row["runs"][2]["state"] = "running"
    assert _cell(row, "forgetting") == "running"
