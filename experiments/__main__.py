"""``python -m experiments``: run, watch and report the thesis' tables.

::

    python -m experiments list
    python -m experiments run cw10 --preset small [--seeds 1,2,3] [--only strategy=finetune,tdgr] [--dry-run]
    python -m experiments status cw10 --preset small
    python -m experiments report cw10 --preset small [--out DIR]
    python -m experiments report all --preset small  # every table with results
    python -m experiments record cw10 --preset small
    python -m experiments plan PLAN.yaml            # several tables' runs in turn (a queue kept in a file)
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from configs import UsageError, comma_items
from configs.cli import CommandParser
from configs.errors import SEED_MAX
from configs.kernel import run_command
from experiments.state import STATES, config_drift, progress_of, run_dir, state_of
from experiments.table import PRESETS, Table, check_commands, load_table, parse_only, table_names

EPILOG = """\
examples:
  python -m experiments run cw10 --preset small --only strategy=finetune,tdgr --seeds 1,2,3
  python -m experiments run ltmb --preset smoke --dry-run         # print every command it would run
  python -m experiments run bb10 --preset small --address auto   # an existing Ray cluster (ray start --head)
  python -m experiments status cw10 --preset small               # done / running / failed / not started
  python -m experiments report cw10 --preset small               # docs/results/cw10-small/report.{md,json,png}
  python -m experiments record cw10 --preset small               # copy finished runs to docs/results/<chapter>/
  python -m experiments plan queue.yaml --parallel 1             # the plan's steps in turn, each a `run`

Running the same command again skips finished runs, resumes stopped ones and starts the rest.
tables: {tables}
"""


OUT_HELP = ("report folder (default docs/results/<table>-<preset>; with --seeds or --only, "
            "RUN_ROOT/reports/<table>-<preset>, so a selection never replaces a committed report)")
PLAN_HELP = """\
Run several tables' selections in turn, as one queue kept in a file: each step is `run TABLE --preset PRESET
[--seeds ...] [--only ...]`, with this command's options. Every step is checked before the first starts; a step
whose runs fail does not stop the next. Running the plan again skips what is done and resumes the rest.

  preset: small
  steps:
    - {table: ltmb, seeds: [2, 3], only: {task: counting}}
    - {table: bb10, seeds: [2], only: {strategy: tdgr, generator: diffusion}}
"""


# Each subcommand's --help: what it does (its one-line help) and examples.
EXAMPLES = {
    "list": ["python -m experiments list"],
    "run": ["python -m experiments run cw10 --preset small --only strategy=finetune,tdgr --seeds 1,2,3",
            "python -m experiments run ltmb --preset smoke --dry-run          # every command it would run",
            "python -m experiments run bb10 --preset small --parallel 1 --cpus-per-run 1 --run-root runs/exp",
            "python -m experiments run cw10 --preset paper --gpus-per-run 1 --address auto   # a Ray cluster"],
    "status": ["python -m experiments status cw10 --preset small",
               "python -m experiments status ltmb --preset small --run-root runs/exp --parallel 1"],
    "report": ["python -m experiments report cw10 --preset small     # docs/results/cw10-small/report.{md,json,png}",
               "python -m experiments report ltmb --preset small --run-root runs/exp --out /tmp/ltmb",
               "python -m experiments report all --preset small      # every table with results, after a record"],
    "record": ["python -m experiments record cw10 --preset small --run-root runs/exp --only strategy=tdgr --seeds 2"],
    "plan": ["python -m experiments plan configs/experiments/plans/small-memory.yaml --parallel 1",
             "python -m experiments plan configs/experiments/plans/small-lifelong.yaml --status"],
}


def _examples(name: str) -> str:
    return "examples:\n" + "\n".join("  " + e for e in EXAMPLES[name])


def _seeds(text: str | None) -> list[int] | None:
    if text is None:
        return None
    items = comma_items(text, flag="--seeds", example="1,2,3")
    try:
        seeds = [int(s) for s in items]
    except ValueError:
        raise UsageError(f"--seeds {text!r}: expected comma-separated integers, e.g. 1,2,3") from None
    if not seeds or len(set(seeds)) != len(seeds):
        raise UsageError(f"--seeds {text!r}: give distinct integers, e.g. 1,2,3")
    if any(not 0 <= s <= SEED_MAX for s in seeds):
        raise UsageError(f"--seeds {text!r}: seeds are integers in [0, {SEED_MAX}]")
    return seeds


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = CommandParser(prog="python -m experiments", formatter_class=argparse.RawDescriptionHelpFormatter,
                                description="The thesis' tables as data: run every run of a table on Ray (embedded "
                                            "or a cluster), see where they stand, and report them as the thesis "
                                            "does.", epilog=EPILOG.replace("{tables}", ", ".join(table_names())))
    sub = p.add_subparsers(dest="command", required=True, metavar="{list,run,status,report,record,plan}")
    sub.add_parser("list", help="the tables, their axes and run counts", description="The tables, their axes and "
                   "run counts.", epilog=_examples("list"), formatter_class=argparse.RawDescriptionHelpFormatter)

    def folders(q: argparse.ArgumentParser) -> None:
        q.add_argument("--run-root", default="runs/experiments",
                       help="where run folders live: RUN_ROOT/<chapter>/<run> (default runs/experiments; on a "
                            "cluster, a folder every node sees)")
        q.add_argument("--records", default=None,
                       help="committed records: a run with RECORDS/<chapter>/<run>/metrics.json counts as done "
                            "(default docs/results where it exists; 'none' to ignore them)")

    def common(q: argparse.ArgumentParser, *, all_tables: bool = False) -> None:
        q.add_argument("table", help="a table name (see `list`) or a path to a table file" + (
            "; 'all': every table with results, each into OUT/<table>-<preset> (OUT default docs/results)"
            if all_tables else ""))
        q.add_argument("--preset", default="small", help=f"size preset: {', '.join(PRESETS)} (default small)")
        q.add_argument("--seeds", default=None, help="comma-separated seeds (default: the table's for the preset)")
        q.add_argument("--only", action="append", default=[], metavar="KEY=VALUE[,VALUE]",
                       help="keep only runs with these axis values (repeatable), e.g. --only strategy=tdgr")
        folders(q)

    def running(q: argparse.ArgumentParser) -> None:
        q.add_argument("--cpus-per-run", type=int, default=1, help="CPUs (threads) each run asks Ray for (default 1)")
        q.add_argument("--parallel", type=int, default=None, metavar="N",
                       help="at most N runs at a time (default: as many as the CPUs allow, CPUs // --cpus-per-run)")
        q.add_argument("--gpus-per-run", type=float, default=0.0,
                       help="GPUs each run asks Ray for; >0 runs them with --accelerator gpu (default 0: CPU)")
        q.add_argument("--address", default=None,
                       help="an existing Ray cluster ('auto' or HOST:PORT); default: Ray embedded on this machine")
        q.add_argument("--dry-run", action="store_true", help="print every command it would run, run nothing")
        q.add_argument("--from-previous", action="store_true",
                       help="resume runs whose last checkpoint is damaged from their previous resume point (the "
                            "front doors' --resume RUN_DIR --from-previous)")

    q = sub.add_parser("run", help="run (or resume) every run of a table, then write its report",
                       description="Run every run of a table not yet done, on Ray (embedded or a cluster), then write "
                                   "its report. Running it again skips finished runs, resumes stopped ones and "
                                   "starts the rest.", epilog=_examples("run"),
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    common(q)
    running(q)
    q.add_argument("--out", default=None, help=OUT_HELP)
    q = sub.add_parser("plan", help="run the steps of a plan file in turn, each a `run` of a table's selection",
                       description=PLAN_HELP, epilog=_examples("plan"),
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    q.add_argument("plan", help="a YAML file: preset and steps (as above)")
    q.add_argument("--status", action="store_true", help="where each step's runs stand and the time left; run nothing")
    folders(q)
    running(q)
    for name, text in (("status", "where every run of a table stands, and the time spent and left"),
                       ("report", "the table: markdown, JSON and a figure"),
                       ("record", "copy the table's finished runs (no checkpoints) into RECORDS/<chapter>/")):
        q = sub.add_parser(name, help=text, description=text[0].upper() + text[1:] + ".", epilog=_examples(name),
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        common(q, all_tables=name == "report")
        if name == "report":
            q.add_argument("--out", default=None, help=OUT_HELP)
        if name == "status":
            q.add_argument("--cpus-per-run", type=int, default=1, help="for the time-left estimate (default 1)")
            q.add_argument("--parallel", type=int, default=None, metavar="N",
                           help="for the time-left estimate: at most N runs at a time")
    return p.parse_args(argv)


def _specs(args: argparse.Namespace, table: Table | None = None) -> tuple[Table, list]:
    """The table (``args.table`` unless given) and its runs selected by --preset, --seeds and --only."""
    table = table or load_table(args.table)
    return table, table.runs(args.preset, seeds=_seeds(args.seeds), only=parse_only(args.only))


def _records(args: argparse.Namespace) -> Path | None:
    """--records as a folder (None: ignore records); a folder given that does not exist is refused, as a misspelt
    one would make every recorded run look not started."""
    if args.records is None:
        return Path("docs/results") if Path("docs/results").is_dir() else None
    if str(args.records).lower() == "none":
        return None
    if not Path(args.records).is_dir():
        raise UsageError(f"--records {args.records!r}: no such folder (give the records' folder, or 'none' to "
                         "ignore records)")
    return Path(args.records)


def _out(args: argparse.Namespace, table: Table) -> Path:
    """The report folder, made now, so that a folder that cannot be written fails before any run, not after: --out,
    else docs/results/<table>-<preset> for the whole table, and RUN_ROOT/reports/<table>-<preset> for a selection
    (--seeds, --only), whose report would otherwise replace the committed report of the whole table."""
    if args.out:
        return _make_folder(Path(args.out))
    name = f"{table.name}-{args.preset}"
    selection = bool(args.seeds or args.only)
    return _make_folder(Path(args.run_root) / "reports" / name if selection else Path("docs/results") / name)


def _make_folder(out: Path) -> Path:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UsageError(f"--out {str(out)!r}: cannot make the report folder ({err.strerror})") from None
    return out


def _references(args: argparse.Namespace, table: Table) -> Path | None:
    """Single-task references for forward transfer: RECORDS/lifelong/reference-<benchmark>-<preset>, else another
    benchmark's at this preset (CW20 repeats CW10's tasks). Each reference file is named by its task and a hash of
    its single-task settings, so a folder made for other settings leaves forward transfer blank, never wrong."""
    records = _records(args)
    if table.chapter != "lifelong" or records is None:
        return None
    for bench in table.axes.get("benchmark", []):
        p = records / "lifelong" / f"reference-{bench}-{args.preset}"
        if p.is_dir():
            return p
    others = sorted(p for p in (records / "lifelong").glob(f"reference-*-{args.preset}") if p.is_dir())
    return others[0] if others else None


def cmd_list() -> int:
    for name in table_names():
        t = load_table(name)
        axes = "; ".join(f"{k}: {', '.join(map(str, v))}" for k, v in t.axes.items())
        print(f"{name:22s} {t.chapter:9s} {len(t.runs('small'))} runs at small  {t.title}\n{'':32s}{axes}")
    return 0


def cmd_status(args: argparse.Namespace) -> int:
    from experiments.runner import check_resources, format_seconds

    check_resources(args.cpus_per_run, 0.0, args.parallel)  # the time-left estimate's, refused as run refuses them
    table, specs = _specs(args)
    if not Path(args.run_root).is_dir():  # a misspelt run root would read as "nothing started": say which was read
        print(f"[experiments] --run-root {args.run_root}: no such folder; runs not recorded read as not started",
              file=sys.stderr)
    states = [state_of(s, args.run_root, _records(args)) for s in specs]
    width = max(len(s.spec.run_id) for s in states)
    for st in states:
        secs = f"  {format_seconds(st.seconds)}" if st.seconds else ""
        at = progress_of(st.folder) if st.state in ("running", "stopped") else None
        where = f"  ({st.folder})" if st.state != "not started" else ""
        print(f"{st.spec.run_id:{width}s}  {st.state:11s}{secs}{f'  at {at}' if at else ''}{where}")
        if st.state == "failed" and st.error:
            print("\n".join("    " + ln for ln in st.error.splitlines()[-5:]))
        if st.state != "not started":
            for line in config_drift(st.spec, st.folder):
                print(f"    config differs from the table's: {line}")
    print(_summary(f"{table.name} {args.preset}", states, args.cpus_per_run, args.parallel))
    return 0


def _summary(name: str, states: Sequence, cpus_per_run: int, parallel: int | None = None) -> str:
    """One line: how many runs stand where, the time they took and an estimate of the time left."""
    from experiments.runner import estimate_remaining, format_seconds

    counts = {k: sum(1 for s in states if s.state == k) for k in STATES}
    spent = sum(s.seconds or 0.0 for s in states if s.state in ("done", "running"))
    slots = max(1, (os.cpu_count() or 1) // max(1, cpus_per_run))
    slots = min(slots, parallel) if parallel else slots
    left = estimate_remaining(list(states), slots)
    return (f"{name}: " + ", ".join(f"{v} {k}" for k, v in counts.items() if v) + f"; {format_seconds(spent)} spent, "
            + (f"about {format_seconds(left)} left at {slots} at a time" if left is not None
               else "time left unknown until a run finishes"))


def _other_runs(args: argparse.Namespace):
    """Another table's runs at this preset (its default seeds), where this run root and the records say they stand,
    and its single-task references: for claims that compare with that table's cells."""
    def runs(other: Table):
        states = [state_of(s, args.run_root, _records(args)) for s in other.runs(args.preset)]
        return states, _references(args, other)

    return runs


def measured_states(table: Table, args: argparse.Namespace) -> list | None:
    """Where the table's selected runs at ``args.preset`` stand (run root, then records); None when none of them has
    results, as a report of nothing would replace one worth keeping."""
    from experiments.report import MEASURED

    _, specs = _specs(args, table)
    states = [state_of(s, args.run_root, _records(args)) for s in specs]
    return states if any(s.state in MEASURED for s in states) else None


def _looked_in(args: argparse.Namespace) -> str:
    records = _records(args)
    where = f"under --run-root {args.run_root} or recorded under --records {records or 'none'}"
    if records is None and args.records is None:  # the default, docs/results, is relative to the project's root
        where += " (no docs/results here: run it from the project's root, or give --records DIR)"
    return where


def cmd_report(args: argparse.Namespace) -> int:
    from experiments.report import write_report

    if args.table == "all":  # every table with results at this preset, each into its own folder
        if args.seeds or args.only:
            raise UsageError("report all: takes no --seeds or --only (each table's report covers its own runs)")
        root = Path(args.out) if args.out else Path("docs/results")
        written = []
        for name in table_names():
            table = load_table(name)
            states = measured_states(table, args)
            if states is None:
                print(f"[experiments] {name}: no run has results at {args.preset}, no report", file=sys.stderr)
                continue
            write_report(table, args.preset, states, _make_folder(root / f"{name}-{args.preset}"),
                         references=_references(args, table), other_runs=_other_runs(args))
            written.append(name)
        if not written:
            raise UsageError(f"report all --preset {args.preset}: no table has results {_looked_in(args)}")
        print(f"[experiments] wrote {len(written)} reports under {root}: {', '.join(written)}")
        return 0
    table = load_table(args.table)
    states = measured_states(table, args)
    if states is None:
        raise UsageError(f"report {table.name} --preset {args.preset}: none of its selected runs has results "
                         f"{_looked_in(args)}; `python -m experiments run {table.name} --preset {args.preset}` "
                         "trains them")
    out = _out(args, table)
    text, _ = write_report(table, args.preset, states, out, references=_references(args, table),
                           other_runs=_other_runs(args))
    print(text, end="")
    print(f"[experiments] wrote {out / 'report.md'}, report.json, report.png")
    return 0


def cmd_record(args: argparse.Namespace) -> int:
    from experiments.records import changed_results, copy_record
    from experiments.state import read_metrics, record_dir

    table, specs = _specs(args)
    records = _records(args)
    if records is None:
        raise UsageError("record needs --records DIR")
    if not Path(args.run_root).is_dir():
        raise UsageError(f"--run-root {args.run_root!r}: no such folder (where `run` put the run folders)")
    n = 0
    for spec in specs:
        src = run_dir(args.run_root, spec)
        if (src / "metrics.json").is_file():
            dst = record_dir(records, spec)
            before = read_metrics(dst)
            copy_record(src, dst)
            change = ""
            if before is not None:  # say what a replaced record's numbers were, so no change goes unseen
                changed = changed_results(before, read_metrics(dst) or {})
                shown = ", ".join(changed[:4]) + (f", {len(changed) - 4} more" if len(changed) > 4 else "")
                change = f" (replaces a record; its metrics.json: {shown or 'the same results'})"
            print(f"[experiments] recorded {spec.run_id} -> {dst}{change}")
            n += 1
    if not n:
        raise UsageError(f"record {table.name} --preset {args.preset}: none of the {len(specs)} selected runs has "
                         f"finished under --run-root {args.run_root} (a finished run folder holds metrics.json)")
    print(f"[experiments] {n} runs recorded under {records}")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from experiments.runner import Progress, check_resources, run_all

    check_resources(args.cpus_per_run, args.gpus_per_run, args.parallel)
    table, specs = _specs(args)
    records = _records(args)
    before = {s.run_id: state_of(s, args.run_root, records) for s in specs}
    check_commands([s for s in specs if before[s.run_id].state not in ("done", "running")])
    for spec in specs:  # a resume keeps the folder's config.yaml: say so, or an edit of the table goes unseen
        drift = [] if before[spec.run_id].state in ("done", "running", "not started") else config_drift(
            spec, run_dir(args.run_root, spec))
        if drift:
            print(f"[experiments] {spec.run_id}: resumes with its own config.yaml, which differs from the table's "
                  f"({'; '.join(drift)}); remove its folder to run it with the table's", file=sys.stderr)
    if args.dry_run:
        for spec in specs:
            st = before[spec.run_id]
            folder = run_dir(args.run_root, spec)
            if st.state in ("done", "running"):
                print(f"# {spec.run_id}: {st.state}, skipped")
                continue
            if not (folder / "metrics.json").is_file():
                cmd = spec.command(folder, threads=args.cpus_per_run, resume=st.state in ("stopped", "failed")
                                   and (folder / "config.yaml").is_file(),
                                   accelerator="gpu" if args.gpus_per_run > 0 else "cpu",
                                   from_previous=args.from_previous)
                print(shlex.join(cmd))
            if spec.after:
                print(shlex.join(spec.after_command(folder, threads=args.cpus_per_run)))
        return 0
    out = _out(args, table)
    progress = Progress(table.name, len(specs))
    states = run_all(specs, run_root=args.run_root, records=records, cpus_per_run=args.cpus_per_run,
                     gpus_per_run=args.gpus_per_run, address=args.address, progress=progress,
                     from_previous=args.from_previous, parallel=args.parallel)
    from experiments.report import write_report

    text, _ = write_report(table, args.preset, states, out, references=_references(args, table),
                           other_runs=_other_runs(args))
    print(text, end="")
    print(f"[experiments] wrote {out / 'report.md'}, report.json, report.png")
    return 0 if all(s.state == "done" for s in states) else 1


def plan_steps(path: str | Path, *, check: bool = True) -> list[list[str]]:
    """The ``run`` arguments of every step of a plan file, each checked (table, preset, seeds, axes; with ``check``
    every run's command too, by its front door: :func:`experiments.table.check_commands`).

    Raises:
        UsageError: an unreadable plan or a bad step, named by its number.
    """
    from configs.compose import load_yaml

    try:
        plan = load_yaml(path)
    except (OSError, ValueError) as err:
        raise UsageError(f"plan {str(path)!r}: cannot read it ({err})") from None
    unknown = sorted(set(plan) - {"preset", "steps"}) if isinstance(plan, dict) else []
    if unknown:
        raise UsageError(f"plan {str(path)!r}: unknown key {unknown[0]!r} (accepted: preset, steps)")
    steps = plan.get("steps") if isinstance(plan, dict) else None
    if not isinstance(steps, list) or not steps:
        raise UsageError(f"plan {str(path)!r}: needs a non-empty list 'steps' (see --help)")
    preset = str(plan.get("preset", "small"))
    if preset not in PRESETS:
        raise UsageError(f"plan {str(path)!r}: preset {preset!r} (accepted: {', '.join(PRESETS)})")
    out = []
    for i, step in enumerate(steps, 1):
        extra = sorted(set(step) - {"table", "seeds", "only"}) if isinstance(step, dict) else None
        if not isinstance(step, dict) or "table" not in step or extra:
            raise UsageError(f"plan {str(path)!r}, step {i}: {step!r}: expected table, and optionally seeds and only"
                             + (f" (not {', '.join(extra)})" if extra else ""))
        only = step.get("only") or {}
        if not isinstance(only, dict):
            raise UsageError(f"plan {str(path)!r}, step {i}: only must map axes to values, got {only!r}")
        seeds = step.get("seeds")
        seeds = ",".join(str(x) for x in (seeds if isinstance(seeds, list) else [seeds])) if seeds is not None else None
        items = [f"{key}=" + ",".join(str(v) for v in (values if isinstance(values, list) else [values]))
                 for key, values in only.items()]
        try:
            specs = load_table(str(step["table"])).runs(preset, seeds=_seeds(seeds), only=parse_only(items))
            if check:
                check_commands(specs)
        except UsageError as err:
            raise UsageError(f"plan {str(path)!r}, step {i}: {err}") from None
        argv = [str(step["table"]), "--preset", preset, *(["--seeds", seeds] if seeds is not None else [])]
        out.append(argv + [a for item in items for a in ("--only", item)])
    return out


def cmd_plan(args: argparse.Namespace) -> int:
    from experiments.runner import check_resources

    check_resources(args.cpus_per_run, args.gpus_per_run, args.parallel)
    steps = plan_steps(args.plan, check=not args.status)
    records = str(_records(args) or "none")
    if args.status:
        seen: dict[str, Any] = {}
        for i, step in enumerate(steps, 1):
            q = parse_args(["status", *step, "--run-root", args.run_root, "--records", records])
            _, specs = _specs(q)
            step_records = _records(q)
            states = [state_of(spec, args.run_root, step_records) for spec in specs]
            for st in states:  # a run two tables share counts once, where it has more left to do
                before = seen.get(st.spec.run_id)
                if before is None or STATES.index(st.state) > STATES.index(before.state):
                    seen[st.spec.run_id] = st
            print(_summary(f"step {i}/{len(steps)} ({shlex.join(step)})", states, args.cpus_per_run, args.parallel))
        print(_summary(f"plan ({len(seen)} runs; one that steps share counted once, by the step with more left)",
                       list(seen.values()), args.cpus_per_run, args.parallel))
        return 0
    options = ["--run-root", args.run_root, "--records", records, "--cpus-per-run", str(args.cpus_per_run),
               "--gpus-per-run", str(args.gpus_per_run)]
    options += ["--parallel", str(args.parallel)] if args.parallel is not None else []
    options += ["--address", args.address] if args.address else []
    options += [flag for flag, on in (("--dry-run", args.dry_run), ("--from-previous", args.from_previous)) if on]
    codes = []
    for i, step in enumerate(steps, 1):
        print(f"[experiments] plan step {i}/{len(steps)}: run {shlex.join(step)}", file=sys.stderr, flush=True)
        codes.append(cmd_run(parse_args(["run", *step, *options])))
    failed = [i for i, c in enumerate(codes, 1) if c]
    print(f"[experiments] plan: {len(steps) - len(failed)}/{len(steps)} steps complete"
          + (f"; steps {', '.join(map(str, failed))} left runs not done" if failed else ""), file=sys.stderr)
    return 1 if failed else 0


def main(argv: Sequence[str] | None = None) -> int:
    def body() -> int:
        args = parse_args(argv)
        if args.command == "list":
            return cmd_list()
        if args.command == "plan":
            return cmd_plan(args)
        if args.preset not in PRESETS:
            raise UsageError(f"--preset {args.preset!r} (accepted: {', '.join(PRESETS)})")
        return {"run": cmd_run, "status": cmd_status, "report": cmd_report, "record": cmd_record}[args.command](args)

    return run_command("experiments", body, interrupted="stopped; run the same command again to go on")


if __name__ == "__main__":
    sys.exit(main())
