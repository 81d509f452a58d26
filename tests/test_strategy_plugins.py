"""A strategy from another package: declared under the entry-point group ``longhorizon.strategies``, named by
``--strategy`` like a built-in one, and refused in one line when it cannot be used."""

from __future__ import annotations

import csv
import json
import textwrap
import warnings

import pytest
from test_lifelong_ewc_packnet import two_task_smoke_run  # tests/ is on sys.path under pytest

from configs import UsageError
from lifelong.fit import main
from lifelong.run import build_strategies, strategy_registry

PLUGIN = '''
from lifelong.strategy import Strategy


class ShrinkStrategy(Strategy):
    """Weight decay as a loss term, from bucket 2 on."""

    name = "shrink"

    def __init__(self, *, lam: float = 1e-3) -> None:
        self.lam, self.buckets_ended = float(lam), 0

    def on_bucket_end(self, trainer, learner, bucket_index, bucket):
        self.buckets_ended += 1

    def loss_terms(self, learner, batch):
        if not self.buckets_ended:
            return {}
        return {"shrink": self.lam * sum((p ** 2).sum() for p in learner.parameters())}

    def state_dict(self):
        return {"buckets_ended": self.buckets_ended}

    def load_state_dict(self, state_dict):
        self.buckets_ended = state_dict["buckets_ended"]


class NotAStrategy:
    name = "plain"
'''


def install_plugin(root, entries: dict[str, str]) -> None:
    """A package on sys.path with its dist-info, as pip would leave it."""
    (root / "shrink_plugin.py").write_text(textwrap.dedent(PLUGIN))
    info = root / "shrink_plugin-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: shrink-plugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[longhorizon.strategies]\n"
                                           + "".join(f"{k} = {v}\n" for k, v in entries.items()))


def test_a_packages_strategy_is_named_by_strategy_and_trains_in_a_run(tmp_path, monkeypatch):
    install_plugin(tmp_path, {"shrink": "shrink_plugin:ShrinkStrategy"})
    monkeypatch.syspath_prepend(str(tmp_path))
    assert strategy_registry()["shrink"] == "shrink_plugin:ShrinkStrategy"
    assert build_strategies(["finetune", "shrink"], {"shrink": {"lam": 0.5}})[1].lam == 0.5
    run = two_task_smoke_run(tmp_path, "shrink", "--set", "strategy_options.shrink.lam=0.01")
    with open(run / "logs" / "csv" / "metrics.csv") as f:
        terms = [float(r["loss/shrink"]) for r in csv.DictReader(f) if r.get("loss/shrink")]
    assert terms and min(terms) > 0  # bucket 2 trained with the plugin's term
    assert json.loads((run / "metrics.json").read_text())["strategies"] == ["shrink"]


def test_a_strategy_that_cannot_be_used_is_refused_naming_it(tmp_path, monkeypatch, capsys):
    install_plugin(tmp_path, {"plain": "shrink_plugin:NotAStrategy", "gone": "no_such_module:Thing",
                              "misnamed": "shrink_plugin:ShrinkStrategy", "ewc": "shrink_plugin:ShrinkStrategy"})
    monkeypatch.syspath_prepend(str(tmp_path))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        registry = strategy_registry()
    assert registry["ewc"] == "callbacks.ewc:EWCStrategy"  # a package cannot replace a built-in strategy
    assert any("'ewc' of entry point 'shrink_plugin:ShrinkStrategy' left out" in str(w.message) for w in caught)
    for name, why in (("plain", "is not a subclass of lifelong.strategy.Strategy"),
                      ("gone", "cannot import 'no_such_module:Thing'"),
                      ("misnamed", "names itself 'shrink'")):
        with pytest.raises(UsageError, match=why):
            build_strategies([name], {})
        assert main(["--strategy", name, "--preset", "smoke", "--run-dir", str(tmp_path / name)]) == 2
        assert why in capsys.readouterr().err and not (tmp_path / name).exists()
