"""Strategies and memory tasks from other packages: declared under the entry-point groups
``longhorizon.strategies`` and ``longhorizon.memory_tasks``, named by ``--strategy`` / ``--task`` like built-in
ones (the memory task in spawned workers too), and refused in one line when they cannot be used."""

from __future__ import annotations

import csv
import json
import textwrap
import warnings

import pytest
from test_lifelong_ewc_packnet import two_task_smoke_run  # tests/ is on sys.path under pytest

from configs import UsageError
from lifelong.fit import main
from lifelong.registry import strategy_registry
from lifelong.run import build_strategies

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


TASK_PLUGIN = '''
from memory.data.tasks import TaskSpec

SHORT_HALLWAY = TaskSpec("envs.ltmb:expert_episode", "envs.ltmb:make_env", "hallway", "minigrid",
                         config={"data": {"env_kwargs": {"length": 2}}})
NOT_A_SPEC = {"producer": "envs.ltmb:expert_episode"}
'''


def install_plugin(root, entries: dict[str, str], *, group: str = "longhorizon.strategies",
                   module: str = "shrink_plugin", source: str = PLUGIN) -> None:
    """A package on sys.path with its dist-info, as pip would leave it."""
    (root / f"{module}.py").write_text(textwrap.dedent(source))
    info = root / f"{module}-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {module}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[{group}]\n" + "".join(f"{k} = {v}\n" for k, v in entries.items()))


def test_a_packages_strategy_is_named_by_strategy_and_trains_in_a_run(tmp_path, monkeypatch):
    install_plugin(tmp_path, {"shrink": "shrink_plugin:ShrinkStrategy"})
    monkeypatch.syspath_prepend(str(tmp_path))
    assert strategy_registry()["shrink"] == "shrink_plugin:ShrinkStrategy"
    from experiments.table import load_table

    table = tmp_path / "mine.yaml"
    table.write_text("table: mine\nchapter: lifelong\naxes:\n  strategy: [finetune, shrink]\n  benchmark: [cw10]\n"
                     "metrics: [average_success]\n")
    assert load_table(table).axes["strategy"] == ["finetune", "shrink"]  # a table may name it too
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


@pytest.fixture
def memory_plugin(tmp_path, monkeypatch):
    """A package declaring memory tasks, loaded; the registry as it was afterwards."""
    from memory.data import tasks

    names = {"short-hallway": "task_plugin:SHORT_HALLWAY", "broken": "no_such_module:SPEC",
             "notspec": "task_plugin:NOT_A_SPEC", "hallway": "task_plugin:SHORT_HALLWAY"}
    (tmp_path / "site").mkdir()
    install_plugin(tmp_path / "site", names, group="longhorizon.memory_tasks", module="task_plugin",
                   source=TASK_PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    builtin_hallway = tasks.TASKS["hallway"]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        tasks.load_plugins()
    yield caught
    for name in names:
        if name not in tasks.BUILTIN_TASKS:
            tasks.TASKS.pop(name, None)
        tasks.PLUGIN_PROBLEMS.pop(name, None)
    assert tasks.TASKS["hallway"] is builtin_hallway


def test_a_packages_memory_task_trains_and_rolls_out_in_spawned_workers(memory_plugin, tmp_path):
    import yaml

    from memory.config import accepted_tasks
    from memory.data import tasks
    from memory.fit import main as memory_main

    assert any("'hallway' of entry point" in str(w.message) for w in memory_plugin)
    assert tasks.TASKS["hallway"].config is None  # a package cannot replace a built-in task
    assert accepted_tasks()[-3:] == ["broken", "notspec", "short-hallway"]
    run = tmp_path / "run"
    assert memory_main(["--task", "short-hallway", "--method", "attention-tuner", "--preset", "smoke",
                        "--set", f"data.cache_dir={tmp_path / 'cache'}", "--set", "data.workers=1",
                        "--set", "eval.workers=1", "--set", "trainer.progress_bar=false",
                        "--run-dir", str(run)]) == 0
    config = yaml.safe_load((run / "config.yaml").read_text())
    assert config["task"] == "short-hallway" and config["data"]["env_kwargs"] == {"length": 2}  # its config layer
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["eval"]["trials"] == 16  # rolled out by a spawned worker, which found the task registered


def test_a_memory_task_that_cannot_be_used_is_refused_naming_why(memory_plugin, tmp_path, capsys):
    from memory.fit import main as memory_main

    for name, why in (("broken", "task 'broken': entry point 'no_such_module:SPEC' cannot be used: No module"),
                      ("notspec", "task 'notspec': entry point 'task_plugin:NOT_A_SPEC' cannot be used: it is a "
                                  "dict, not a memory.data.tasks.TaskSpec")):
        assert memory_main(["--task", name, "--method", "vanilla", "--preset", "smoke",
                            "--run-dir", str(tmp_path / name)]) == 2
        assert why in capsys.readouterr().err and not (tmp_path / name).exists()
