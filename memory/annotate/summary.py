"""Time per demonstration, as in the thesis' annotation-time table (appendix "Annotating Memory Dependency Pairs").

The thesis reports, per task, the time it took a person to collect 10 demonstrations and to annotate them (Hallway:
2 min 9 sec against 5 min 59 sec). :func:`summarize` reads what the tool recorded (``annotation_times.json``) and
the pairs as saved, and :func:`format_summary` prints one row per demonstration and the table's totals and means.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from memory.annotate.store import AnnotationStore


def duration(seconds: float | None) -> str:
    """``129.0`` -> ``"2 min 9 sec"`` (the thesis' style); ``None`` -> ``"-"``."""
    if seconds is None:
        return "-"
    s = round(seconds)
    if s < 60:
        return f"{seconds:.1f} sec"
    minutes, s = divmod(s, 60)
    if minutes < 60:
        return f"{minutes} min {s} sec"
    hours, minutes = divmod(minutes, 60)
    return f"{hours} h {minutes} min {s} sec"


def summarize(root: str | Path) -> dict[str, Any]:
    """Per-demonstration and total annotation and collection times of a dataset.

    Returns:
        ``task``, ``count``, ``annotated`` (how many carry annotations), ``rows`` (``index``, ``steps``, ``pairs``,
        ``annotated``, ``annotation_seconds``, ``collection_seconds``; times ``None`` when not recorded), and
        ``annotation`` / ``collection``: ``{"demonstrations", "total_seconds", "mean_seconds"}`` over the
        demonstrations with a recorded time, plus ``ratio`` (mean annotation / mean collection time, or ``None``).
    """
    store = AnnotationStore(root, writable=False)
    times = store.read_times()
    flags = store.annotated_flags()
    rows = []
    for i in range(len(store)):
        pairs = store.pairs(i)
        entry = times.get(str(i), {})
        rows.append({
            "index": i,
            "steps": store.length(i),
            "pairs": len(pairs or []),
            "annotated": flags[i],
            "annotation_seconds": entry.get("annotation_seconds"),
            "collection_seconds": entry.get("collection_seconds"),
        })

    def total(key: str) -> dict[str, Any]:
        values = [r[key] for r in rows if r[key] is not None]
        return {
            "demonstrations": len(values),
            "total_seconds": float(sum(values)),
            "mean_seconds": float(sum(values) / len(values)) if values else None,
        }

    annotation, collection = total("annotation_seconds"), total("collection_seconds")
    ratio = None
    if annotation["mean_seconds"] and collection["mean_seconds"]:
        ratio = annotation["mean_seconds"] / collection["mean_seconds"]
    return {
        "dataset": str(store.root),
        "task": store.ds.task,
        "count": len(store),
        "annotated": sum(flags),
        "rows": rows,
        "annotation": annotation,
        "collection": collection,
        "ratio": ratio,
    }


def format_summary(summary: dict[str, Any]) -> str:
    """The summary as text: one line per demonstration, then the thesis-style table."""
    lines = [
        (f"{summary['dataset']}: task {summary['task']}, {summary['count']} demonstrations, "
         f"{summary['annotated']} annotated"),
        "",
        f"{'demo':>5} {'steps':>6} {'pairs':>6} {'annotated':>9}  {'annotation time':>16}  {'collection time':>16}",
    ]
    for r in summary["rows"]:
        lines.append(
            f"{r['index']:>5} {r['steps']:>6} {r['pairs']:>6} {'yes' if r['annotated'] else 'no':>9}  "
            f"{duration(r['annotation_seconds']):>16}  {duration(r['collection_seconds']):>16}"
        )
    a, c = summary["annotation"], summary["collection"]
    collected = f"{duration(c['total_seconds'])} ({c['demonstrations']} timed)"
    annotated = f"{duration(a['total_seconds'])} ({a['demonstrations']} timed)"
    lines += [
        "",
        f"{'Task':<20} {'Demonstration Collection Time':>32} {'Annotation Time':>32}",
        f"{summary['task']:<20} {collected:>32} {annotated:>32}",
        f"{'per demonstration':<20} {duration(c['mean_seconds']):>32} {duration(a['mean_seconds']):>32}",
    ]
    if summary["ratio"] is not None:
        lines.append(f"annotating took {summary['ratio']:.2f}x the time of collecting (thesis: 2 to 3x)")
    return "\n".join(lines)
