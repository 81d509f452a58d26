"""The replay-quality figure of the generative-replay strategies (the thesis' generation-quality ablation).

After every bucket the generator's quality on held-out real demonstrations of each task seen so far is recorded
(``callbacks.replay.quality``: the average diffusion loss for diffusion generators); this draws one line per task
over the buckets and their average, so a rising line shows how much generative replay has degraded the generation
of that past task.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from callbacks.plots import save_figure_atomic

NON_METRICS = ("bucket", "task", "task_name")


PLOTTED = ("diffusion_loss_l1", "energy_distance", "nn_distance_real_to_gen")
"""The panels, where present: the thesis' L1 diffusion loss (diffusion generators only; the training loss may be L2,
logged as ``diffusion_loss``), the energy distance between generated and real states, and how far each real state
is from its nearest generated one (coverage)."""


def quality_metrics(records: Sequence[Mapping[str, Any]]) -> list[str]:
    """The plotted metrics present in the records, in :data:`PLOTTED` order."""
    present = {k for r in records for k in r if k not in NON_METRICS}
    return [m for m in PLOTTED if m in present]


def plot_replay_quality(path: str | Path, records: Sequence[Mapping[str, Any]], task_names: Sequence[str], *,
                        title: str = "") -> None:
    """One panel per metric: x the bucket after which it was measured, y the metric, one line per task and a
    black one for the average over the tasks measured after that bucket (the thesis' curve).

    Args:
        path: the PNG to write (atomically).
        records: ``{"bucket", "task", "task_name", <metric>: value, ...}`` rows.
        task_names: the benchmark's tasks (legend labels).
        title: figure title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = quality_metrics(records) or ["diffusion_loss"]
    fig, axes = plt.subplots(1, len(metrics), figsize=(5.5 * len(metrics), 3.8), squeeze=False)
    tasks = sorted({int(r["task"]) for r in records})
    for ax, metric in zip(axes[0], metrics):
        for t in tasks:
            rows = sorted((r for r in records if int(r["task"]) == t and metric in r), key=lambda r: r["bucket"])
            if rows:
                ax.plot([r["bucket"] for r in rows], [r[metric] for r in rows], marker="o", markersize=3,
                        label=task_names[t].removesuffix("-v3"))
        buckets = sorted({int(r["bucket"]) for r in records})
        mean = [(b, [r[metric] for r in records if int(r["bucket"]) == b and metric in r]) for b in buckets]
        mean = [(b, sum(v) / len(v)) for b, v in mean if v]
        if len(tasks) > 1 and mean:
            ax.plot([b for b, _ in mean], [v for _, v in mean], color="black", lw=2, label="average")
        if buckets:
            ax.set_xticks(buckets)
        ax.set_xlabel("after bucket")
        ax.set_ylabel(metric.replace("_", " "))
        ax.grid(alpha=0.3)
    axes[0][-1].legend(fontsize=7, loc="best")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    save_figure_atomic(fig, path)
