"""Preset composition, config validation and the run folder."""

import re
from dataclasses import dataclass, field
from typing import Literal

import pytest

from configs import ConfigError, RunFolder, UsageError, check_choice, compose, parse_overrides, write_json_atomic


@dataclass
class Train:
    lr: float = 1e-4
    epochs: int = 250
    mode: Literal["a", "b"] = "a"
    sizes: tuple[int, ...] = (512, 512)


@dataclass
class Config:
    seed: int = 1
    name: str | None = None
    train: Train = field(default_factory=Train)


def test_layers_compose_in_order(tmp_path):
    base = tmp_path / "base.yaml"
    base.write_text("train:\n  lr: 0.01\n  epochs: 5\n")
    small = tmp_path / "small.yaml"
    small.write_text("train:\n  epochs: 3\n")
    cfg = compose(Config, [base, small, {"seed": 7}], overrides=["train.mode=b", "train.sizes=[4, 4, 4]"])
    assert cfg.train.lr == 0.01 and cfg.train.epochs == 3 and cfg.seed == 7
    assert cfg.train.mode == "b" and cfg.train.sizes == (4, 4, 4)
    assert cfg.name is None


@pytest.mark.parametrize(
    "override, named",
    [("train.lrr=1", "train.lrr"), ("train.epochs=many", "train.epochs"), ("train.mode=c", "train.mode"),
     ("seed=1.5", "seed"), ("train=3", "train")],
)
def test_bad_keys_and_values_are_named(override, named):
    with pytest.raises(ConfigError, match=named.replace(".", r"\.")):
        compose(Config, [], overrides=[override])


def test_malformed_yaml_names_the_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("train: [unclosed\n")
    with pytest.raises(ConfigError, match="bad.yaml") as err:
        compose(Config, [bad])
    assert "\n" not in str(err.value) and "at line 2, column 1" in str(err.value)  # one line, with where
    listy = tmp_path / "list.yaml"
    listy.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="mapping"):
        compose(Config, [listy])


def test_override_syntax_is_checked():
    assert parse_overrides(["a.b=1", "a.c=x"]) == {"a": {"b": 1, "c": "x"}}
    with pytest.raises(ConfigError, match="key.sub=value"):
        parse_overrides(["novalue"])


def test_check_choice_lists_accepted_names():
    with pytest.raises(UsageError, match="unknown strategy 'tdgrr'; accepted: finetune, tdgr"):
        check_choice("tdgrr", ["finetune", "tdgr"], what="strategy")


def test_run_folder_create_open_and_refuse_overwrite(tmp_path):
    run = RunFolder.create(tmp_path / "run", prefix="x")
    run.save_config({"seed": 3})
    assert RunFolder.open(run.path).load_config() == {"seed": 3}
    assert run.last_checkpoint() is None
    with pytest.raises(UsageError, match="--resume"):
        RunFolder.create(run.path, prefix="x")
    spaced = RunFolder.create(tmp_path / "a run", prefix="x")  # the command it suggests can be pasted
    spaced.save_config({"seed": 3})
    with pytest.raises(UsageError, match=re.escape(f"pass --resume '{tmp_path / 'a run'}' to continue it")):
        RunFolder.create(spaced.path, prefix="x")
    with pytest.raises(UsageError, match="no config.yaml"):
        RunFolder.open(tmp_path / "nothing")
    record = tmp_path / "record"  # a committed record: read, never written to (no checkpoints/ appears in it)
    record.mkdir()
    (record / RunFolder.CONFIG).write_text("seed: 1\n")
    assert RunFolder.existing(record).load_config() == {"seed": 1}
    assert sorted(p.name for p in record.iterdir()) == [RunFolder.CONFIG]
    with pytest.raises(UsageError, match="cannot evaluate .*no config.yaml"):
        RunFolder.existing(tmp_path / "nothing", action="evaluate")
    auto = RunFolder.create(None, prefix="tdgr", root=tmp_path / "runs")
    assert auto.path.name.startswith("tdgr-") and auto.checkpoints.is_dir() and auto.logs.is_dir()
    group = RunFolder.create(tmp_path / "seeds", prefix="x", subfolders=False)
    assert group.path.is_dir() and not group.checkpoints.exists() and not group.logs.exists()
    memory_run = tmp_path / "m"  # a run folder handed to the other chapter's command names the right one
    memory_run.mkdir()
    (memory_run / RunFolder.CONFIG).write_text("task: hallway\nmethod: vanilla\nseed: 1\n")
    with pytest.raises(UsageError, match=r"is a memory.fit run folder \(python -m memory.fit --resume .*\), not a "
                                         "lifelong one"):
        RunFolder.existing(memory_run).check_chapter("lifelong")
    assert RunFolder.existing(memory_run).check_chapter("memory").path == memory_run
    (tmp_path / "a-file").write_text("")  # a folder that cannot be made is named, with why
    with pytest.raises(UsageError, match=r"cannot make the run folder '.*a-file/run': Not a directory"):
        RunFolder.create(tmp_path / "a-file" / "run", prefix="x")


def test_a_run_folder_another_process_holds_is_refused_and_free_once_it_ends(tmp_path):
    import subprocess
    import sys

    from configs.run import folder_in_use, release_folders

    run = RunFolder.create(tmp_path / "run", prefix="x")
    run.save_config({"seed": 3})
    assert folder_in_use(run.path)  # this process holds it until its command ends
    release_folders()
    assert not folder_in_use(run.path)
    holder = subprocess.Popen(  # another process resumes it and stays
        [sys.executable, "-c", "import sys; from configs import RunFolder; RunFolder.open(sys.argv[1]); "
         "print('held', flush=True); sys.stdin.read()", str(run.path)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        assert folder_in_use(run.path)
        with pytest.raises(UsageError, match=r"run folder '.*run' is in use by another process \(it holds run.lock\)"):
            RunFolder.open(run.path)
        fresh = tmp_path / "fresh"  # a folder another process is making is refused too, before its config exists
        holder2 = subprocess.Popen(
            [sys.executable, "-c", "import sys; from configs import RunFolder; RunFolder.create(sys.argv[1], "
             "prefix='x'); print('held', flush=True); sys.stdin.read()", str(fresh)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert holder2.stdout.readline().strip() == "held"
        with pytest.raises(UsageError, match="in use by another process"):
            RunFolder.create(fresh, prefix="x")
        holder2.kill()
        holder2.wait()
    finally:
        holder.kill()  # however it ends, the kernel frees the lock
        holder.wait()
    assert not folder_in_use(run.path)
    assert RunFolder.open(run.path).load_config() == {"seed": 3}
    release_folders()


def test_atomic_json_leaves_no_temporary_files(tmp_path):
    write_json_atomic(tmp_path / "m.json", {"a": 1.0})
    write_json_atomic(tmp_path / "m.json", {"a": 2.0})
    assert (tmp_path / "m.json").read_text().strip().startswith("{")
    assert [p.name for p in tmp_path.iterdir()] == ["m.json"]


def test_csv_logs_survive_a_resume(tmp_path):
    """Lightning's CSV logger deletes metrics.csv when it starts; ours keeps the interrupted run's rows."""
    import csv

    from configs import make_loggers

    run = RunFolder.create(tmp_path / "run", prefix="x")
    run.save_config({"seed": 1})
    first = make_loggers(run)[0]
    first.log_metrics({"loss": 1.0}, step=0)
    first.save()
    again = make_loggers(RunFolder.open(run.path))[0]  # the resumed process
    again.log_metrics({"loss": 0.5, "success": 0.2}, step=1)  # a new column too
    again.save()
    rows = list(csv.DictReader(open(run.logs / "csv" / "metrics.csv")))
    assert [(r["step"], r["loss"]) for r in rows] == [("0", "1.0"), ("1", "0.5")]
    assert rows[0]["success"] == "" and rows[1]["success"] == "0.2"


def test_rows_a_resumed_run_logs_again_are_dropped_when_it_ends(tmp_path):
    """The epoch a kill cut off is redone after the resume: its rows are kept once, the later ones, in place;
    rows of another writer at the same step (an evaluation) and a side model's own steps stay."""
    import csv

    from configs import make_loggers
    from configs.run import compact_csv

    run = RunFolder.create(tmp_path / "run", prefix="x")
    run.save_config({"seed": 1})
    first = make_loggers(run)[0]
    first.log_metrics({"loss": 1.0}, step=0)
    first.log_metrics({"loss": 0.9}, step=1)  # the epoch the kill cuts off
    first.log_metrics({"gen/loss": 3.0}, step=1)  # a side model at its own step 1
    first.save()
    with open(run.logs / "csv" / "metrics.csv", "a") as f:
        f.write("2,0.")  # a row the kill cut in half
    again = make_loggers(RunFolder.open(run.path))[0]
    again.log_metrics({"loss": 0.8}, step=1)  # redone after the resume
    again.log_metrics({"success": 0.5}, step=1)
    again.log_metrics({"loss": 0.7}, step=2)
    again.finalize("success")
    rows = list(csv.DictReader(open(run.logs / "csv" / "metrics.csv")))
    assert [(r["step"], r["loss"], r["gen/loss"], r["success"]) for r in rows] == [  # in the logging order
        ("0", "1.0", "", ""), ("1", "0.8", "", ""), ("1", "", "3.0", ""), ("1", "", "", "0.5"), ("2", "0.7", "", "")]
    assert compact_csv(run.logs / "csv" / "metrics.csv") == 0  # nothing left to drop


def test_rows_a_resume_did_not_redo_keep_their_place(tmp_path):
    """--from-previous goes back past a side model's newer checkpoint: the learner's rows are logged again, the side
    model's are not; the file still reads in the uninterrupted run's order."""
    from configs.run import compact_csv

    path = tmp_path / "metrics.csv"
    path.write_text("step,loss,gen/loss\n4,0.5,\n70,,0.9\n5,0.4,\n4,0.5,\n5,0.4,\n")
    assert compact_csv(path) == 2
    assert path.read_text().splitlines()[1:] == ["4,0.5,", "70,,0.9", "5,0.4,"]


def test_logged_rows_are_on_disk_before_every_checkpoint(tmp_path):
    """The CSV logger buffers rows; a checkpoint written before they reach the file would resume without them."""
    from types import SimpleNamespace

    from callbacks.checkpoint import FlushLogs
    from configs import make_loggers

    run = RunFolder.create(tmp_path / "run", prefix="x")
    run.save_config({"seed": 1})
    logger = make_loggers(run)[0]
    logger.log_metrics({"loss": 1.0}, step=0)
    FlushLogs().on_save_checkpoint(SimpleNamespace(loggers=[logger]), None, {})
    assert (run.logs / "csv" / "metrics.csv").read_text().splitlines()[1:] == ["1.0,0"]


def test_library_notices_are_dropped_and_other_lines_kept(caplog):
    import logging

    from configs import quiet_library_notices

    quiet_library_notices()
    quiet_library_notices()  # idempotent: one filter per logger
    ckpt_log = logging.getLogger("lightning.pytorch.trainer.connectors.checkpoint_connector")
    assert sum(type(f).__name__ == "_DropLines" for f in ckpt_log.filters) == 1
    with caplog.at_level(logging.INFO):
        ckpt_log.info("`weights_only` was not set, defaulting to `False`.")
        logging.getLogger("torchrl").info("Initialized LazyTensorStorage with torch.Size([675]) shape")
        logging.getLogger("torchrl").info("a replay buffer line worth keeping")
        ckpt_log.info("Restored all states from the checkpoint")
    assert [r.getMessage() for r in caplog.records] == ["a replay buffer line worth keeping",
                                                        "Restored all states from the checkpoint"]
