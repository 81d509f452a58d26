"""Records keep no path of the machine a run ran on, and no checkpoints; the README quotes only what they hold."""

from __future__ import annotations

import json

from experiments.records import PROJECT_ROOT, copy_record
from experiments.table import PRESETS

RESULTS = PROJECT_ROOT / "docs" / "results"


def test_a_record_writes_every_machine_path_relative_and_leaves_checkpoints_out(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv("LONGHORIZON_CACHE", str(cache))
    run = tmp_path / "runs" / "memory" / "hallway-small-vanilla-1"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "last.ckpt").write_bytes(b"weights")
    (run / "metrics.json").write_text(json.dumps({"curves_plot": f"{run}/curves.png", "success_rate": 0.5}))
    venv_file = "/opt/envs/lh/lib/python3.11/site-packages/lightning/pytorch/callbacks/model_checkpoint.py"
    (run / "harness.log").write_text(
        f"attempt 1: -m memory.fit --run-dir {run} --set trainer.threads=1\n"
        f"{venv_file}:881: Checkpoint directory {run}/checkpoints exists and is not empty.\n"
        f"demonstrations from {cache}/hallway/abc\n"
        f'  File "{PROJECT_ROOT}/memory/run.py", line 10, in main\n'
        "/usr/local/pyenv/versions/3.11.7/lib/python3.11/multiprocessing/resource_tracker.py:254: UserWarning\n")
    record = copy_record(run, tmp_path / "docs" / "results" / "memory" / run.name)

    assert not (record / "checkpoints").exists()
    log = (record / "harness.log").read_text()
    assert str(tmp_path) not in log and "/opt/" not in log and str(PROJECT_ROOT) not in log
    assert "--run-dir . --set" in log
    assert "site-packages/lightning/pytorch/callbacks/model_checkpoint.py:881: Checkpoint directory checkpoints " in log
    assert "demonstrations from $LONGHORIZON_CACHE/hallway/abc" in log
    assert 'File "memory/run.py", line 10' in log
    assert "\npython3.11/multiprocessing/resource_tracker.py:254: UserWarning" in log and "/usr/" not in log
    assert json.loads((record / "metrics.json").read_text())["curves_plot"] == "curves.png"


def test_run_seconds_takes_the_runs_own_clock_and_refuses_one_attempts_time_for_a_resumed_run(tmp_path):
    from experiments.state import run_seconds

    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "harness.json").write_text(json.dumps({"seconds": 200.0, "resumed": False}))
    assert run_seconds(folder) == 200.0
    (folder / "harness.json").write_text(json.dumps({"seconds": 200.0, "resumed": True}))
    assert run_seconds(folder) is None  # the last attempt's seconds are not the run's
    assert run_seconds(folder, {"timing": {"total_seconds": 1800.0}}) == 1800.0  # the memory run's own clock
    resumed = {"total_seconds": 1800.0, "resumed": True}
    assert run_seconds(folder, {"timing": {**resumed, "processes": 2}}) == 1800.0  # its clock went on across resumes
    assert run_seconds(folder, {"timing": resumed}) is None  # written before the clock was kept: one process's time
    (folder / "timing.json").write_text(json.dumps({"total_seconds": 3600.0}))
    assert run_seconds(folder) == 3600.0  # lifelong's timing.json


def test_a_benchmark_without_its_own_references_takes_another_benchmarks_at_the_same_preset(tmp_path):
    import argparse

    from experiments.__main__ import _references
    from experiments.table import load_table

    args = argparse.Namespace(records=str(tmp_path), preset="small")
    cw20 = load_table("cw20")
    assert _references(args, cw20) is None
    (tmp_path / "lifelong" / "reference-cw10-smoke").mkdir(parents=True)
    assert _references(args, cw20) is None  # another preset's references never stand in
    (tmp_path / "lifelong" / "reference-cw10-small").mkdir()
    assert _references(args, cw20) == tmp_path / "lifelong" / "reference-cw10-small"  # CW20 repeats CW10's tasks
    (tmp_path / "lifelong" / "reference-cw20-small").mkdir()
    assert _references(args, cw20) == tmp_path / "lifelong" / "reference-cw20-small"  # its own come first


def test_every_number_in_the_readme_results_tables_is_in_the_report_its_section_links():
    import re

    readme = (PROJECT_ROOT / "README.md").read_text()
    results = readme[readme.index("\n## Results"):]
    results = results[:results.index("\n## ", 1)]
    sections = results.split("\n### ")[1:]
    assert sections
    number = re.compile(r"(?<![\d.])-?\d+\.\d(?!\d)")
    checked = 0
    for section in sections:
        title = section.splitlines()[0]
        links = re.findall(r"\]\((docs/results/[^)]+/report\.md)\)", section)
        assert links, f"{title}: links no report"
        reports = "\n".join((PROJECT_ROOT / link).read_text() for link in links)
        rows = [ln for ln in section.splitlines() if ln.startswith("| ") and not ln.startswith("|---")][1:]
        for row in rows:
            for value in number.findall(row):
                assert value in reports, f"{title}: {value} in the row {row!r} is in none of {links}"
                checked += 1
    assert checked > 30


def _slug(heading: str) -> str:
    """A Markdown heading's anchor as GitHub makes it: lower case, punctuation dropped, spaces to hyphens."""
    import re

    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def test_every_relative_link_of_the_readme_and_docs_reaches_its_file_and_heading():
    import re

    pages = [PROJECT_ROOT / "README.md", *sorted((PROJECT_ROOT / "docs").rglob("*.md"))]
    link = re.compile(r"\]\(([^)\s]+)\)")

    def prose(file):  # code blocks hold no links and no headings
        return re.sub(r"```.*?```", "", file.read_text(), flags=re.S)

    anchors: dict = {}  # each linked page's heading anchors, read once
    checked = 0
    for page in pages:
        text = prose(page)
        for target in link.findall(text):
            if re.match(r"[a-z]+:", target):  # https:, mailto:
                continue
            path, _, anchor = target.partition("#")
            file = (page.parent / path).resolve() if path else page
            where = f"{page.relative_to(PROJECT_ROOT)}: ({target})"
            assert file.exists(), f"{where} names no file"
            if anchor and file.suffix == ".md":
                if file not in anchors:
                    anchors[file] = {_slug(h) for h in re.findall(r"^#+ (.+)$", prose(file), re.M)}
                assert anchor in anchors[file], f"{where}: no heading has the anchor #{anchor}"
            checked += 1
    assert checked > 50


def test_record_says_what_a_replaced_record_changes(tmp_path, capsys):
    from experiments.__main__ import main
    from experiments.records import changed_results
    from experiments.state import record_dir, run_dir
    from experiments.table import load_table, parse_only

    assert changed_results({"success_rate": 0.25, "selected": {"step": 30}, "total_seconds": 9.0},
                           {"success_rate": 0.5, "selected": {"step": 60}, "total_seconds": 7.0}) == \
        ["success_rate 0.25 -> 0.5"]  # results only: the clock and the step counters are not results
    assert changed_results({"eval": {"success_rate": 0.5}}, {"success_rate": 0.5}) == \
        ["eval.success_rate 0.5 -> none", "success_rate none -> 0.5"]
    records, root = tmp_path / "records", tmp_path / "runs"
    records.mkdir()
    args = ["record", "ltmb", "--preset", "small", "--seeds", "1", "--only", "task=hallway", "--only",
            "method=vanilla", "--run-root", str(root), "--records", str(records)]
    (spec,) = load_table("ltmb").runs("small", seeds=[1], only=parse_only(["task=hallway", "method=vanilla"]))
    run = run_dir(root, spec)
    run.mkdir(parents=True)
    (run / "metrics.json").write_text(json.dumps({"success_rate": 0.039}))
    assert main(args) == 0
    assert "(replaces" not in capsys.readouterr().out  # a first record replaces nothing
    assert main(args) == 0
    assert "(replaces a record; its metrics.json: the same results)" in capsys.readouterr().out
    (run / "metrics.json").write_text(json.dumps({"success_rate": 0.87}))
    assert main(args) == 0
    assert "(replaces a record; its metrics.json: success_rate 0.039 -> 0.87)" in capsys.readouterr().out
    assert json.loads((record_dir(records, spec) / "metrics.json").read_text()) == {"success_rate": 0.87}


def test_every_committed_report_is_what_report_all_regenerates_from_the_committed_records(tmp_path, capsys):
    """A record recorded (or replaced) without its tables' reports regenerated, another table's claims included,
    fails here; so does a committed report of a table that has no results."""
    from experiments.__main__ import main

    for preset in PRESETS:
        committed = {p.parent.name for p in RESULTS.glob(f"*-{preset}/report.md")}
        out = tmp_path / preset
        assert main(["report", "all", "--preset", preset, "--run-root", str(tmp_path / "none"),
                     "--records", str(RESULTS), "--out", str(out)]) == (0 if committed else 2)
        written = {p.parent.name for p in out.glob("*/report.md")}
        assert written == committed, f"at {preset}: regenerated {sorted(written)}, committed {sorted(committed)}"
        for name in sorted(committed):
            for file in ("report.md", "report.json"):
                assert (out / name / file).read_text() == (RESULTS / name / file).read_text(), (
                    f"{RESULTS / name / file} is not what `python -m experiments report all --preset {preset}` "
                    f"writes from the records")
