"""Compare any finished runs: one table row per method, mean and 90% CI over its seeds, and a plot.

The report of the experiments harness (:mod:`experiments.report`) for run folders that no table names: the runs
are grouped by config here, then reported as a table would be.

``python -m lifelong.fit`` writes one run folder per seed; this command reads any number of them (or folders that
hold them), groups the runs whose configs differ only in the seed and the hardware, and reports for each group the
Continual World metrics (average success, forgetting, forward transfer) and the wall time, as the thesis' tables do
(``mean +- 90% CI``). A run finished before its single-task references existed gets its forward transfer computed
here, from its success matrix and the references now in the cache (``python -m lifelong.reference``).

Usage::

    python -m lifelong.report runs/tdgr-cw10-small-* runs/finetune-cw10-small-* --out runs/report

writes ``report.md`` (the tables), ``report.json`` (every number) and ``report.png`` (average success over the
stream, per method, and the final average success of every seed) into ``--out``, and prints the tables.
"""

from __future__ import annotations

import hashlib
import json
import os
import shlex
import sys
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from configs import RunFolder, UsageError, from_dict, make_dir, to_dict, write_json_atomic
from configs.cli import CommandParser
from lifelong.config import LifelongConfig
from lifelong.metrics import mean_ci90, metrics_by_columns, position_columns

# Settings that say where and how fast a run went, not what it computed: runs that differ only here (and in the
# seed) are seeds of one method.
_NOT_IN_GROUP: dict[str, tuple[str, ...]] = {
    "": ("seed", "strategy_overrides"),  # merged into the sections already; older configs list every strategy's
    "data": ("workers", "cache_dir"),
    "eval": ("workers", "reference_dir"),
    "trainer": ("accelerator", "devices", "num_nodes", "strategy", "progress_bar", "threads"),
}
METRICS = ("average_success", "forgetting", "forward_transfer")


@dataclass
class RunRecord:
    """One finished run: its folder, config, metrics (forward transfer filled in when possible) and wall time."""

    path: Path
    config: LifelongConfig
    metrics: dict[str, Any]
    seconds: float | None

    @property
    def threads(self) -> int | None:
        return self.config.trainer.threads

    @property
    def label(self) -> str:
        """``tdgr (diffusion, r=0.9)``: the strategies, with the generator and replay ratio of generative ones."""
        extras = []
        for name in self.config.strategies:
            opts = self.config.strategy_options.get(name) or {}
            if "generator" in opts:
                extras.append(str(opts["generator"]))
            if "replay_ratio" in opts:
                extras.append(f"r={opts['replay_ratio']}")
        base = "+".join(self.config.strategies)
        return f"{base} ({', '.join(extras)})" if extras else base

    @property
    def stream(self) -> str:
        return ",".join(self.config.tasks) if self.config.tasks else self.config.benchmark

    def group_key(self) -> str:
        """A hash of the config without the seed and the hardware settings."""
        cfg = to_dict(self.config)
        for section, keys in _NOT_IN_GROUP.items():
            target = cfg if not section else cfg.get(section, {})
            for k in keys:
                target.pop(k, None)
        return hashlib.sha256(json.dumps(cfg, sort_keys=True, default=str).encode()).hexdigest()[:8]


@dataclass
class Group:
    """The seeds of one method on one stream and preset."""

    label: str
    stream: str
    preset: str
    key: str
    runs: list[RunRecord] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {"label": self.label, "stream": self.stream, "preset": self.preset,
                               "config_hash": self.key, "seeds": [r.config.seed for r in self.runs],
                               "runs": [str(r.path) for r in self.runs]}
        for k in METRICS:
            values = [r.metrics[k] for r in self.runs if isinstance(r.metrics.get(k), (int, float))]
            out[k] = mean_ci90(values) if values else None  # over the seeds that have it (its "n"), as report.md
        secs = [r.seconds for r in self.runs if r.seconds is not None]
        out["hours"] = mean_ci90([s / 3600 for s in secs]) if len(secs) == len(self.runs) else None
        out["curve"] = self.curve()
        return out

    def curve(self) -> list[float] | None:
        """Average success over the benchmark's tasks after every bucket (row 0: before training), mean of seeds."""
        mats = [np.asarray(r.metrics["success_matrix"], dtype=float) for r in self.runs]
        if len({m.shape for m in mats}) != 1:
            return None
        return [float(v) for v in np.mean([m.mean(axis=1) for m in mats], axis=0)]


def _is_lifelong_run(folder: Path) -> bool:
    try:
        return "success_matrix" in json.loads((folder / "metrics.json").read_text())
    except (OSError, ValueError, TypeError):
        return False


def find_runs(paths: Sequence[str | Path]) -> list[Path]:
    """Run folders (a ``config.yaml`` beside a ``metrics.json``): those named, and the ``lifelong.fit`` runs found at
    any depth below a named folder that is not itself a run.

    Raises:
        UsageError: a path that does not exist, or one with no finished run in or under it.
    """
    found: list[Path] = []
    for raw in paths:
        p = Path(raw)
        if not p.exists():
            raise UsageError(f"no such run folder: {str(p)!r}")
        if (p / RunFolder.CONFIG).is_file() and (p / "metrics.json").is_file():
            runs = [p]
        else:
            runs = sorted(m.parent for m in p.rglob("metrics.json")
                          if (m.parent / RunFolder.CONFIG).is_file() and _is_lifelong_run(m.parent))
            unfinished = sorted(c.parent for c in p.rglob(RunFolder.CONFIG) if not (c.parent / "metrics.json").is_file()
                                and RunFolder(c.parent).chapter() == "lifelong")
            if unfinished:  # said, not skipped in silence: the report holds fewer seeds than the folder
                print(f"lifelong.report: left out {len(unfinished)} unfinished run(s) under {str(p)!r}: "
                      + ", ".join(str(u.relative_to(p)) for u in unfinished), file=sys.stderr)
        if not runs:
            unfinished = (p / RunFolder.CONFIG).is_file()
            raise UsageError(f"{str(p)!r} holds no finished lifelong.fit run (a config.yaml beside a metrics.json)"
                             + (f"; this run has not finished: resume it with python -m lifelong.fit --resume "
                                f"{shlex.quote(str(p))}" if unfinished else ""))
        found += [r for r in runs if r not in found]
    return found


def _with_forward_transfer(cfg: LifelongConfig, metrics: dict[str, Any]) -> dict[str, Any]:
    """``metrics`` with forward transfer computed from the references now cached, if it was missing and can be."""
    from lifelong.run import build_strategies, build_stream, load_reference

    if isinstance(metrics.get("forward_transfer"), (int, float)) or "forgetting" not in metrics:
        return metrics  # already there, or a blurry stream (not defined)
    strategies = build_strategies(cfg.strategies, cfg.strategy_options)
    stream = build_stream(cfg, strategies)  # the run's own stream, and its columns (PackNet on CW20: its positions)
    columns = position_columns(strategies, stream)
    names = [c.name for c in columns] if columns is not None else list(stream.task_names)
    if list(metrics.get("task_names", [])) != names or stream.bucket_tasks is None:
        return metrics  # not the columns this config makes: left as the run wrote them
    reference, note = load_reference(cfg, stream.task_names)
    if reference is None:
        return {**metrics, "forward_transfer_reference": f"missing: {note}"}
    m = np.asarray(metrics["success_matrix"], dtype=float)
    if not cfg.eval.before_first:
        m[0] = 0.0
    redone = metrics_by_columns(m, stream, columns, reference)
    return {**metrics, **{k: v for k, v in redone.items() if k.startswith("forward_transfer")},
            "forward_transfer_computed_by": "lifelong.report"}


def load_run(path: str | Path, *, reference_dir: str | Path | None = None) -> RunRecord:
    """One finished run folder as a :class:`RunRecord`; ``reference_dir`` overrides where its single-task
    references are looked up (default: the run's ``eval.reference_dir``, else the cache).

    Raises:
        UsageError: an unreadable ``config.yaml`` or ``metrics.json``, or metrics without a success matrix.
    """
    run = RunFolder.existing(path).check_chapter("lifelong")
    try:
        cfg = from_dict(LifelongConfig, run.load_config())
    except Exception as err:  # noqa: BLE001 - a config error of any kind, named with its folder
        raise UsageError(f"{run.config_path}: not a lifelong.fit config ({err})") from None
    try:
        metrics = json.loads(run.metrics_path.read_text())
    except (OSError, ValueError) as err:
        raise UsageError(f"{run.metrics_path}: unreadable metrics ({err})") from None
    if reference_dir is not None:
        cfg.eval.reference_dir = str(reference_dir)
    from lifelong.run import with_resolved_options

    try:  # a run saved before its config wrote out every generator setting groups with one saved after
        cfg = with_resolved_options(cfg)
    except UsageError:
        pass  # options this code no longer builds: grouped as saved
    if not isinstance(metrics, dict) or "success_matrix" not in metrics or "average_success" not in metrics:
        raise UsageError(f"{run.metrics_path}: no success_matrix/average_success: not a lifelong.fit metrics file")
    seconds = None
    timing = run.path / "timing.json"
    if timing.is_file():
        try:
            seconds = json.loads(timing.read_text()).get("total_seconds")
        except ValueError:
            pass  # an unreadable timing file only loses the wall time
    return RunRecord(path=run.path, config=cfg, metrics=_with_forward_transfer(cfg, metrics), seconds=seconds)


def group_runs(records: Sequence[RunRecord]) -> list[Group]:
    """Runs grouped by everything but seed and hardware; labels made unique with the config hash if two collide."""
    groups: dict[str, Group] = {}
    for r in records:
        key = r.group_key()
        if key not in groups:
            groups[key] = Group(label=r.label, stream=r.stream, preset=r.config.preset, key=key)
        twin = next((o for o in groups[key].runs if o.config.seed == r.config.seed), None)
        if twin is not None:  # one seed twice would count one run as two in the interval
            raise UsageError(f"{str(twin.path)!r} and {str(r.path)!r} are the same run (same config, seed "
                             f"{r.config.seed}): name one of them")
        groups[key].runs.append(r)
    seen = Counter((g.label, g.stream, g.preset) for g in groups.values())
    for g in groups.values():
        if seen[(g.label, g.stream, g.preset)] > 1:
            g.label = f"{g.label} [{g.key}]"
        g.runs.sort(key=lambda r: r.config.seed)
    return list(groups.values())


def as_table(groups: Sequence[Group]) -> tuple[Any, list[Any]]:
    """The groups as an ad-hoc experiments table (one row per group) and its run states, so that the report is
    the experiments harness' own."""
    from experiments.state import RunState
    from experiments.table import Axis, RunSpec, Table

    axes = {"strategy": [g.label for g in groups], "benchmark": sorted({g.stream for g in groups})}
    table = Table(name="lifelong.report", chapter="lifelong", title="finished lifelong.fit runs, grouped by config",
                  axes=axes, axis_specs={n: Axis(n, identity=True) for n in axes},
                  metrics=list(METRICS), reference={}, seeds={})
    states = []
    paths = [r.path.resolve() for g in groups for r in g.runs]
    common = Path(os.path.commonpath(paths)) if len(paths) > 1 else paths[0].parent
    for g in groups:
        for r in g.runs:  # named from the folder the runs share (a sweep's seed-1 with its parent)
            spec = RunSpec(chapter="lifelong", preset=g.preset, seed=int(r.config.seed),
                           axes={"strategy": g.label, "benchmark": g.stream}, variant={}, arguments=(),
                           run_id=str(r.path.resolve().relative_to(common)))
            states.append(RunState(spec, "done", r.path, r.path / "metrics.json", r.seconds))
    return table, states


def report(paths: Sequence[str | Path], out: str | Path | None = None, *,
           reference_dir: str | Path | None = None) -> tuple[list[Group], str]:
    """Group the finished runs under ``paths``; write ``report.{md,json,png}`` into ``out`` if given."""
    from experiments.report import build_rows, markdown, plot

    groups = group_runs([load_run(p, reference_dir=reference_dir) for p in find_runs(paths)])
    table, states = as_table(groups)
    references = Path(reference_dir) if reference_dir is not None else None
    rows = build_rows(table, states, references=references, metrics_of={str(r.path): r.metrics
                                                                        for g in groups for r in g.runs})
    text = markdown(table, ",".join(sorted({g.preset for g in groups})), rows, runs="run folders under the folder they "
                    "share")
    if out is not None:
        folder = make_dir(out, what="report folder")
        (folder / "report.md").write_text(text)
        write_json_atomic(folder / "report.json", {"groups": [g.summary() for g in groups]})
        plot(table, ",".join(sorted({g.preset for g in groups})), rows, folder / "report.png")
    return groups, text


def main(argv: Sequence[str] | None = None) -> int:
    p = CommandParser(
        prog="python -m lifelong.report",
        description="Tables (mean ± 90% CI over seeds) and a plot of finished lifelong.fit runs.",
        epilog="example: python -m lifelong.report runs/tdgr-* runs/finetune-* --out runs/report",
    )
    p.add_argument("runs", nargs="+", help="run folders, or folders holding them at any depth")
    p.add_argument("--out", default=None, help="folder for report.md, report.json and report.png")
    p.add_argument("--reference-dir", default=None,
                   help="single-task references to compute missing forward transfer from (default: each run's "
                        "eval.reference_dir, else $LONGHORIZON_CACHE/reference or ~/.cache/longhorizon/reference)")
    args = p.parse_args(argv)
    try:
        if args.reference_dir is not None and not Path(args.reference_dir).is_dir():
            raise UsageError(f"--reference-dir {args.reference_dir}: no such folder (python -m lifelong.reference "
                             "writes the references; give the folder it wrote them to)")
        _, text = report(args.runs, args.out, reference_dir=args.reference_dir)
    except UsageError as err:
        print(f"lifelong.report: error: {err}", file=sys.stderr)
        return 2
    print(text, end="")
    if args.out:
        print(f"[lifelong.report] wrote {Path(args.out) / 'report.md'}, report.json, report.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
