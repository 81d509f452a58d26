"""A table's report, as the thesis reports: mean +- 90% interval over seeds, Welch's t-test against the reference
row, the thesis' value beside each cell; markdown, JSON and a figure (bars with intervals, learning curves with the
median and interquartile range over seeds).

Every number comes from the runs' own ``metrics.json`` (in the run root, else in the committed records); a run that
failed or has not run is a cell that says so, never a blank.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from configs import write_json_atomic
from configs.run import finite_json
from configs.stats import mean_ci90, welch_p
from experiments.claims import evaluate, metrics_of_table, other_tables, sentence
from experiments.state import RunState, config_drift
from experiments.table import (
    GENERATIVE,
    METRICS,
    RunSpec,
    Table,
    _text,
    after_trials,
    cache_metric_parts,
    learned_metric_parts,
)

DISPLAY = {"finetune": "Finetune", "multitask": "Multitask", "ewc": "oEWC", "packnet": "PackNet", "dgr": "DGR",
           "tdgr": "t-DGR", "cril": "CRIL", "l2": "L2", "vanilla": "Vanilla Transformer",
           "attention-tuner": "AttentionTuner"}
METRIC_NAMES = {name: heading for chapter in METRICS.values() for name, heading in chapter.items()}
# States whose metrics a report reads: finished runs, and outdated records (a record with part of the table's metrics).
MEASURED = ("done", "outdated")


def _lifelong_metrics(state: RunState, references: Path | None) -> dict[str, Any] | None:
    """A lifelong run's metrics, with forward transfer filled in from the single-task references if missing."""
    metrics = state.metrics()
    if metrics is None or isinstance(metrics.get("forward_transfer"), (int, float)) or references is None:
        return metrics
    from lifelong.report import load_run

    try:
        return load_run(state.folder, reference_dir=references).metrics
    except Exception:  # noqa: BLE001 - forward transfer only; the run's own metrics still count
        return metrics


def metric_label(name: str) -> str:
    """A metric column's heading: ``cache:16/attention`` -> ``K=16 attention``, ``learned:2/2`` -> ``learned,
    part 2/2``."""
    if name.startswith("learned:"):
        return "learned, part " + name.removeprefix("learned:")
    if name.startswith("cache:"):
        budget = name.removeprefix("cache:")
        if budget == "full":
            return "full cache"
        tokens, policy, window, score, heads = cache_metric_parts(name)
        return (f"K={tokens} {policy}" + ("" if window is None else f", window {window}")
                + ("" if score == "max" else f", {score} score") + ("" if heads == "tuned" else ", every head"))
    return METRIC_NAMES.get(name, name)


def _cache_value(metrics: Mapping[str, Any], name: str, trials: int | None = None) -> float | None:
    """``cache:full`` or ``cache:K/POLICY[/wN][/SCORE][/all]`` from the run's ``memory.evaluate`` rows (the last
    row that matches).

    ``/wN``: the attention policy with N recent tokens always kept; without it, the default window
    (``memory.cache.CacheBudget``: K // 2). ``/SCORE``: its token score (default ``max``; rows written before the
    score was a setting are ``max``); ``/all``: every head scoring (default the tuned head). A recency window is the
    whole budget, so its rows match any window, score and heads. Only rows over the table's number of evaluation
    trials count: ``trials`` (its after step's ``--trials``), else the run's own (an evaluation by hand with other
    ``--trials`` is not the table's).
    """
    from memory.cache import CacheBudget

    rows = (metrics.get("after") or {}).get("rows", [])
    if trials is None:
        trials = (metrics.get("eval") or {}).get("trials")
    if isinstance(trials, int):
        rows = [r for r in rows if r.get("trials") == trials]
    if name == "cache:full":
        found = [r for r in rows if r.get("policy") == "full"]
    else:
        tokens, policy, window, score, heads = cache_metric_parts(name)
        if window is None and policy == "attention" and tokens.isdigit() and int(tokens) >= 2:
            window = CacheBudget(tokens=int(tokens), policy="attention").window
        found = [r for r in rows if r.get("policy") == policy and str(r.get("tokens")) == tokens
                 and (policy != "attention" or (r.get("window") == window and (r.get("score") or "max") == score
                                                and (r.get("heads") == "all") == (heads == "all")))]
    return found[-1].get("success_rate") if found else None


def learned_value(metrics: Mapping[str, Any], name: str) -> float | None:
    """``learned:K/P``: the mean success of each task right after its own bucket, ``s_i(i)``, over the K-th of P
    equal parts of a hard-boundary stream (CW20's second pass: ``learned:2/2``)."""
    pass_of = learned_metric_parts(name)
    matrix = metrics.get("success_matrix")
    if not matrix or pass_of is None:
        return None
    part, parts = pass_of
    buckets, columns = len(matrix) - 1, len(matrix[0])
    tasks = metrics.get("bucket_tasks")
    if tasks is None:  # records written before bucket_tasks: CW10 and CW20 streams cycle through the columns
        if metrics.get("forgetting") is None or buckets % columns:
            return None  # a blurry stream (no forgetting) has no task of its own per bucket
        tasks = [b % columns for b in range(buckets)]
    if buckets % parts:
        return None
    size = buckets // parts
    span = range((part - 1) * size, part * size)
    return float(np.mean([matrix[b + 1][tasks[b]] for b in span]))


def selects_weights(metrics: Mapping[str, Any]) -> bool:
    """Whether a memory run's preset selected weights (by held-out loss) rather than keeping its final ones."""
    return (metrics.get("selected") or {}).get("by", "last") != "last"


def metric_value(chapter: str, metrics: Mapping[str, Any], name: str, *, trials: int | None = None) -> float | None:
    """A run's value of the metric ``name``; ``trials``: the evaluation trials of the table's cache rows (its after
    step's ``--trials``; default the run's own)."""
    if chapter == "lifelong" and name.startswith("learned:"):
        return learned_value(metrics, name)
    if chapter == "memory":
        if name.startswith("cache:"):
            v = _cache_value(metrics, name, trials)
        elif name == "success":
            v = metrics.get("success_rate")
        elif name in ("success_final", "success_selected"):
            # final: the thesis' protocol, evaluated beside the selected weights where a preset selects by held-out loss
            selected = selects_weights(metrics)
            if name == "success_selected":
                v = metrics.get("success_rate") if selected else None
            else:
                v = (metrics.get("final") or {}).get("success_rate") if selected else metrics.get("success_rate")
        else:
            v = metrics.get(name)
    else:
        v = metrics.get(name)
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def curve_of(chapter: str, state: RunState, metrics: Mapping[str, Any]) -> tuple[list[float], list[float]] | None:
    """(x, y) of one run's learning curve: lifelong, average success after every bucket (0: before training);
    memory, success rate of the rollouts during training (else held-out action accuracy) against the step."""
    if chapter == "lifelong":
        m = metrics.get("success_matrix")
        if not m:
            return None
        rows = np.asarray(m, dtype=float).mean(axis=1)
        return list(range(len(rows))), [float(v) for v in rows]
    path = state.folder / "logs" / "csv" / "metrics.csv"
    if not path.is_file():
        return None
    points: dict[str, dict[float, float]] = {"eval/success": {}, "val/acc": {}}
    with path.open() as f:
        for row in csv.DictReader(f):
            for key in points:
                if row.get(key) not in (None, "") and row.get("step") not in (None, ""):
                    # an epoch redone after a resume logs its step again: keep the last
                    points[key][float(row["step"])] = float(row[key])
    for key in points:
        if len(points[key]) >= 2:
            xs, ys = zip(*sorted(points[key].items()))
            return list(xs), list(ys)
    return None


def _label(table: Table, spec: RunSpec) -> str:
    method = DISPLAY.get(spec.method, spec.method)
    if table.chapter == "lifelong":
        gen = spec.axes.get("generator")
        if spec.method in ("tdgr", "dgr", "cril") and gen:
            method = f"{method} ({gen})"
    return method


def build_rows(table: Table, states: Sequence[RunState], *, references: Path | None = None,
               metrics_of: Mapping[str, Mapping[str, Any]] | None = None,
               extra_metrics: Sequence[str] = ()) -> list[dict[str, Any]]:
    """One row per combination of axes but the seed: metric statistics, per-seed values, p against the
    reference, the thesis' value, and where each run stands.

    Args:
        table: the table.
        states: its runs' states.
        references: single-task references to fill in a lifelong run's missing forward transfer from.
        metrics_of: run folder -> metrics already loaded (used instead of reading ``metrics.json``).
        extra_metrics: metrics computed beside the table's columns (the claims' own, e.g. ``learned:2/2``).
    """
    wanted = list(table.metrics) + [m for m in extra_metrics if m not in table.metrics]
    own_trials = after_trials(table.after)
    groups: dict[tuple, list[RunState]] = {}
    for st in states:
        groups.setdefault(st.spec.group(), []).append(st)
    rows: list[dict[str, Any]] = []
    values_by_group: dict[tuple, dict[str, dict[str, float]]] = {}
    curves_by_group: dict[tuple, list[tuple[list[float], list[float]]]] = {}
    notes: dict[tuple, list[str]] = {}
    unselected: dict[tuple, int] = {}  # memory runs whose preset selects no weights (the final ones are the result)
    for key, members in groups.items():
        vals: dict[str, dict[str, float]] = {m: {} for m in wanted}
        curves = []
        for st in members:
            if st.state not in MEASURED:
                continue
            if metrics_of is not None and str(st.folder) in metrics_of:
                metrics = metrics_of[str(st.folder)]
            else:
                metrics = _lifelong_metrics(st, references) if table.chapter == "lifelong" else st.metrics()
            if metrics is None:
                continue
            if table.chapter == "memory" and not selects_weights(metrics):
                unselected[key] = unselected.get(key, 0) + 1
            note = metrics.get("forward_transfer_reference")
            if "forward_transfer" in table.metrics and isinstance(note, str) and not isinstance(
                    metrics.get("forward_transfer"), (int, float)) and "forgetting" in metrics:
                notes.setdefault(key, []).append(f"{st.spec.run_id}: {note}")
            for m in wanted:
                v = metric_value(table.chapter, metrics, m, trials=own_trials)
                if v is not None:
                    vals[m][str(st.spec.seed)] = v
            c = curve_of(table.chapter, st, metrics)
            if c is not None:
                curves.append(c)
        values_by_group[key] = vals
        curves_by_group[key] = curves
    for key, members in groups.items():
        spec = members[0].spec
        ref_axes = table.reference_axes(spec.axes)
        ref_key = tuple(sorted((k, _text(v)) for k, v in ref_axes.items()))
        is_reference = bool(table.reference) and ref_key == key  # without a reference row, no row is one
        drift = {st.spec.run_id: config_drift(st.spec, st.folder) for st in members if st.state in MEASURED}
        row: dict[str, Any] = {
            "label": _label(table, spec),
            "method": spec.method,
            "generator": spec.axes.get("generator") if spec.method in GENERATIVE else None,
            "benchmark": spec.axes.get("benchmark") if table.chapter == "lifelong" else None,
            "task": spec.axes.get("task") if table.chapter == "memory" else None,
            "variant": {k: v for k, v in spec.variant.items()},
            "axes": dict(spec.axes),
            "is_reference": is_reference,
            "runs": {str(st.spec.seed): {"state": st.state, "run": st.spec.run_id,
                                         **({"error": (st.error or "").splitlines()[-1:]}
                                            if st.state in ("failed", "outdated") else {}),
                                         "hours": round(st.seconds / 3600, 3)
                                         if st.seconds and st.state in MEASURED else None,
                                         **({"config_drift": drift[st.spec.run_id]} if drift.get(st.spec.run_id)
                                            else {})}
                     for st in sorted(members, key=lambda s: s.spec.seed)},
            "metrics": {},
        }
        for m in wanted:
            values = values_by_group[key][m]
            stat: dict[str, Any] = {"mean": None, "ci90": None, "n": 0, "values": values}
            if values:
                stat.update(mean_ci90(list(values.values())))
            ref_values = values_by_group.get(ref_key, {}).get(m, {})
            stat["p_vs_reference"] = (None if is_reference or not table.reference
                                      else welch_p(list(values.values()), list(ref_values.values())))
            thesis = table.thesis_value(spec.axes, m)
            stat["thesis"] = None if thesis is None else {"mean": thesis[0] / 100,
                                                          "ci90": None if math.isnan(thesis[1]) else thesis[1] / 100}
            if m == "success_selected" and not values:
                measured = sum(1 for st in members if st.state in MEASURED)
                stat["no_selection"] = bool(measured) and unselected.get(key, 0) == measured
            row["metrics"][m] = stat
        row["curves"] = _median_iqr(curves_by_group[key])
        row["notes"] = notes.get(key, [])
        hours = [r["hours"] for r in row["runs"].values() if r["hours"] is not None]
        row["hours"] = float(np.mean(hours)) if hours else None
        rows.append(row)
    order = {(_text(v)): i for i, v in enumerate(table.axes[table.method_axis])}
    rows.sort(key=lambda r: tuple([_sort(table, r)] + [order.get(r["method"], 99)]))
    return rows


def _sort(table: Table, row: Mapping[str, Any]) -> tuple:
    out = []
    for name, values in table.axes.items():
        if name == table.method_axis:
            continue
        texts = [_text(v) for v in values]
        v = _text(row["axes"].get(name))
        out.append(texts.index(v) if v in texts else -1)
    return tuple(out)


def _median_iqr(curves: Sequence[tuple[list[float], list[float]]]) -> dict[str, list[float]] | None:
    if not curves:
        return None
    grid = sorted(set.intersection(*[set(x) for x, _ in curves]))
    if not grid:
        return None
    ys = np.array([[dict(zip(x, y))[g] for g in grid] for x, y in curves])
    q25, med, q75 = np.percentile(ys, [25, 50, 75], axis=0)
    return {"x": [float(g) for g in grid], "median": med.tolist(), "q25": q25.tolist(), "q75": q75.tolist(),
            "n": len(curves)}


def _pct(x: float | None, ci: float | None = None) -> str:
    if x is None:
        return ""
    if ci is None or (isinstance(ci, float) and math.isnan(ci)):
        return f"{100 * x:.1f}"
    return f"{100 * x:.1f} ± {100 * ci:.1f}"


def _cell(row: Mapping[str, Any], metric: str) -> str:
    stat = row["metrics"][metric]
    if stat["n"]:
        return _pct(stat["mean"], stat["ci90"])
    if stat.get("no_selection"):
        return "(no selection)"
    states = {r["state"] for r in row["runs"].values()}
    if "failed" in states:
        return "failed"
    if "running" in states:
        return "running"
    if "trained" in states:
        return "not evaluated"
    if states & set(MEASURED):  # finished runs without this value: forward transfer without references,
        # forgetting and forward transfer where boundaries are blurry (Multitask), the final weights of older records
        return "n/a" if metric in ("forward_transfer", "forgetting") else "not measured"
    if "stopped" in states:
        return "stopped"
    return "not run"


def _p(p: float | None) -> str:
    return "" if p is None else (f"{p:.3f}" if p >= 0.001 else f"{p:.1e}")


def _varying(table: Table) -> list[str]:
    """The axes that take several values in the table, but the method and (lifelong) the generator, which the
    row label already names."""
    return [n for n, vs in table.axes.items()
            if n != table.method_axis and len(vs) > 1 and not (table.chapter == "lifelong" and n == "generator")]


def _axis_cell(table: Table, row: Mapping[str, Any], name: str) -> str:
    spec = table.axis_specs[name]
    if spec.applies_to is not None and row["method"] not in spec.applies_to:
        return ""
    return _text(row["axes"].get(name))


def markdown(table: Table, preset: str, rows: Sequence[Mapping[str, Any]],
             runs: str = "run folder names under `<chapter>/`") -> str:
    """The report's text; ``runs`` says what the per-seed table's run column names."""
    varying = _varying(table)
    ref = ", ".join(f"{k}={_text(v)}" for k, v in table.reference.items())
    lines = [f"# {table.name} ({preset})", ""]
    if table.title:
        lines += [table.title, ""]
    thesis = bool(table.thesis)  # a table beyond the thesis has no published values: no thesis columns
    lines += ["Mean ± 90% confidence interval over seeds (Student t), in percent; "
              + (f"p: Welch's t-test against the reference row ({ref}) with the same other axes" if ref
                 else "no reference row to test the rows against")
              + ("; thesis: the published value." if thesis else
                 " (no published values: not a thesis table)." if table.beyond_thesis else
                 " (the thesis publishes no number for this table)."), ""]
    head = ["method", *varying]
    for m in table.metrics:
        head += [metric_label(m), *(["thesis"] if thesis else []), *(["p"] if ref else [])]
    head += ["seeds", "hours"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["label"] + (" (ref)" if r["is_reference"] else "")]
        cells += [_axis_cell(table, r, n) for n in varying]
        for m in table.metrics:
            s = r["metrics"][m]
            t = s["thesis"]
            cells += [_cell(r, m), *([_pct(t["mean"], t["ci90"]) if t else ""] if thesis else []),
                      *([_p(s["p_vs_reference"])] if ref else [])]
        done = sum(1 for x in r["runs"].values() if x["state"] in MEASURED)
        cells += [f"{done}/{len(r['runs'])}", f"{r['hours']:.2f}" if r["hours"] is not None else ""]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", f"Per seed (percent; {runs}):", ""]
    head = ["method", *varying, "seed", *[metric_label(m) for m in table.metrics], "state", "run"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        for seed, info in r["runs"].items():
            vals = [_pct(r["metrics"][m]["values"].get(seed)) for m in table.metrics]
            lines.append("| " + " | ".join([r["label"], *[_axis_cell(table, r, n) for n in varying], seed, *vals,
                                             info["state"], info["run"]]) + " |")
    for state, head in (("failed", "Failed runs (last log line):"),
                        ("outdated", "Outdated records (their cells show what they measured; `run` runs them again "
                                     "and `record` replaces them):")):
        listed = [(r["label"], s, i) for r in rows for s, i in r["runs"].items() if i["state"] == state]
        if listed:
            lines += ["", head, ""]
            lines += [f"- {label}, seed {s} (`{i['run']}`): {' '.join(i.get('error') or [])}" for label, s, i in listed]
    drifted = [(r["label"], s, i) for r in rows for s, i in r["runs"].items() if i.get("config_drift")]
    if drifted:
        lines += ["", "Runs whose config differs from what the table's command builds now (their cells show what "
                  "they ran; `record` from a new run replaces them):", ""]
        lines += [f"- {label}, seed {s} (`{i['run']}`): {'; '.join(i['config_drift'])}" for label, s, i in drifted]
    missing = [n for r in rows for n in r.get("notes", [])]
    if missing:
        lines += ["", "Forward transfer n/a where no single-task reference exists (`python -m lifelong.reference` "
                  "writes them):", ""] + [f"- {n}" for n in missing]
    if table.notes:
        lines += ["", table.notes]
    return "\n".join(lines) + "\n"


def plot(table: Table, preset: str, rows: Sequence[Mapping[str, Any]], path: Path) -> Path:
    """Bars with 90% intervals for the first metric (thesis values as black marks) and the learning curves
    (median and interquartile range over seeds)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metric = table.metrics[0]
    fig, (ax_bar, ax_curve) = plt.subplots(1, 2, figsize=(13, 4.5), gridspec_kw={"width_ratios": [1, 1]})
    varying = _varying(table)
    for i, r in enumerate(rows):
        s = r["metrics"][metric]
        color = f"C{i % 10}"
        if s["n"]:
            err = None if s["ci90"] is None or math.isnan(s["ci90"]) else [[s["ci90"]], [s["ci90"]]]
            ax_bar.bar(i, s["mean"], yerr=err, color=color, alpha=0.7, capsize=3)
            ax_bar.scatter([i] * len(s["values"]), list(s["values"].values()), color="k", s=8, zorder=3)
        else:
            ax_bar.text(i, 0.02, _cell(r, metric), rotation=90, ha="center", va="bottom", fontsize=7)
        if s["thesis"]:
            ax_bar.plot([i - 0.4, i + 0.4], [s["thesis"]["mean"]] * 2, color="k", lw=2)
        c = r.get("curves")
        if c:
            label = r["label"] + "".join(f" {n}={_axis_cell(table, r, n)}" for n in varying if _axis_cell(table, r, n))
            ax_curve.plot(c["x"], c["median"], color=color, label=label)
            ax_curve.fill_between(c["x"], c["q25"], c["q75"], color=color, alpha=0.2)
    names = [r["label"] + "".join(f"\n{_axis_cell(table, r, n)}" for n in varying) for r in rows]
    ax_bar.set_xticks(range(len(rows)), names, rotation=60, ha="right", fontsize=7)
    ax_bar.set(ylim=(0, 1.05), ylabel=metric_label(metric),
               title=f"{table.name} {preset}: mean ± 90% CI (dots: seeds; black bar: thesis)")
    if table.chapter == "lifelong":
        ax_curve.set(xlabel="bucket (0: before training)", ylabel="average success over the tasks",
                     title="after every bucket: median and IQR over seeds", ylim=(0, 1.05))
    else:
        ax_curve.set(xlabel="training step", ylabel="success during training (else held-out accuracy)",
                     title="median and IQR over seeds", ylim=(0, 1.05))
    if ax_curve.lines:
        ax_curve.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def find_row(rows: Sequence[Mapping[str, Any]], axes: Mapping[str, Any], defaults: Mapping[str, Any]) -> Any:
    """The row whose axes match ``axes`` (compared as the thesis' cells are, :func:`_text`); among several, the one
    whose other axes are at their defaults; None when no single row is named."""
    def value(row: Mapping[str, Any], k: str) -> str:
        return _text(row["axes"].get(k, defaults.get(k)))

    hits = [r for r in rows if all(value(r, k) == _text(v) for k, v in axes.items())]
    if len(hits) > 1:
        hits = [r for r in hits if all(k in axes or defaults.get(k) is None or value(r, k) == _text(defaults[k])
                                       for k in r["axes"])]
    return hits[0] if len(hits) == 1 else None


# Another table's runs at the same preset and the single-task references its forward transfer needs.
OtherRuns = Callable[[Table], tuple[Sequence[RunState], Path | None]]


def check_claims(table: Table, rows: Sequence[Mapping[str, Any]], *,
                 other_runs: OtherRuns | None = None) -> list[dict[str, Any]]:
    """The table's claims (:mod:`experiments.claims`) on its rows; a claim on another table's cell reads that
    table's runs at the same preset through ``other_runs`` (none given: those sides are not measured)."""
    from experiments.table import load_table

    if not table.claims:
        return []
    by_table: dict[str, tuple[Table, Sequence[Mapping[str, Any]]]] = {table.name: (table, rows)}
    for name in other_tables(table.claims, table.name):
        other = load_table(name)
        states, references = other_runs(other) if other_runs is not None else ([], None)
        by_table[name] = (other, build_rows(other, states, references=references,
                                            extra_metrics=metrics_of_table(table.claims, name, table.name)))

    def cells(side) -> dict[str, float] | None:
        t, rs = by_table[side.table or table.name]
        row = find_row(rs, side.axes, {n: spec.default for n, spec in t.axis_specs.items()})
        if row is None:
            return None
        stat = row["metrics"].get(side.metric)
        return {} if stat is None else dict(stat["values"])

    return evaluate(table.claims, table.name, cells)


def write_report(table: Table, preset: str, states: Sequence[RunState], out: str | Path, *,
                 references: Path | None = None, other_runs: OtherRuns | None = None) -> tuple[str, dict[str, Any]]:
    """Write ``report.md``, ``report.json`` and ``report.png`` into ``out``; return the markdown and the JSON.

    ``other_runs(table)``: another table's runs at this preset and its references, for claims on its cells."""
    rows = build_rows(table, states, references=references,
                      extra_metrics=metrics_of_table(table.claims, table.name, table.name))
    claims = check_claims(table, rows, other_runs=other_runs)
    text = markdown(table, preset, rows)
    if claims:
        whose = "This project's claims (beyond the thesis)" if table.beyond_thesis else "The thesis' claims"
        text += (f"\n{whose} at `{preset}` (means over seeds in percent; p: Welch's t-test between two rows, the "
                 "paired t-test over seeds between two metrics of one row):\n\n" + "".join(f"- {sentence(c)}\n"
                                                                                       for c in claims))
    data = {"table": table.name, "preset": preset, "chapter": table.chapter, "title": table.title,
            "reference": table.reference, "metrics": table.metrics, "claims": claims,
            "rows": [{k: v for k, v in r.items() if k not in ("label",)} | {"label": r["label"]} for r in rows]}
    data = finite_json(json.loads(json.dumps(data, default=_jsonable)))
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "report.md").write_text(text)
    write_json_atomic(folder / "report.json", data)
    plot(table, preset, rows, folder / "report.png")
    return text, data


def _jsonable(x: Any) -> Any:
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return str(x)
