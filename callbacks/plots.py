"""Tables and figures every lifelong run writes: the success matrix as CSV and as a heatmap PNG."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from configs.run import atomic_file


def _row_label(row: int) -> str:
    return "before training" if row == 0 else f"after bucket {row}"


def write_success_csv(path: str | Path, matrix: np.ndarray, task_names: Sequence[str]) -> None:
    """One row per evaluation point (row 0 before training), one column per task; empty cells not yet evaluated."""
    with atomic_file(path, "w") as f:
        w = csv.writer(f)
        w.writerow(["row", "after", *task_names])
        for r, values in enumerate(np.asarray(matrix)):
            w.writerow([r, _row_label(r), *("" if np.isnan(v) else f"{v:.4f}" for v in values)])


def plot_success_heatmap(path: str | Path, matrix: np.ndarray, task_names: Sequence[str], *, title: str = "") -> None:
    """Heatmap of s_i(t): rows are evaluation points, columns tasks, colour the success rate."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = np.asarray(matrix, dtype=float)
    fig, ax = plt.subplots(figsize=(max(4.5, 1.5 + 0.75 * m.shape[1]), max(3.0, 1.5 + 0.45 * m.shape[0])))
    im = ax.imshow(np.ma.masked_invalid(m), vmin=0.0, vmax=1.0, cmap="viridis", aspect="auto")
    for r in range(m.shape[0]):
        for c in range(m.shape[1]):
            if not np.isnan(m[r, c]):
                ax.text(c, r, f"{m[r, c]:.2f}", ha="center", va="center", fontsize=7,
                        color="white" if m[r, c] < 0.6 else "black")
    short = [t.removesuffix("-v3") for t in task_names]
    ax.set_xticks(range(m.shape[1]), short, rotation=60, ha="right", fontsize=8)
    ax.set_yticks(range(m.shape[0]), ["before"] + [f"after {r}" for r in range(1, m.shape[0])], fontsize=8)
    ax.set_xlabel("task evaluated")
    ax.set_ylabel("evaluation point (bucket)")
    if title:
        ax.set_title(title, fontsize=9)
    fig.colorbar(im, ax=ax, fraction=0.04, label="success rate")
    fig.tight_layout()
    save_figure_atomic(fig, path)


FIGURE_FORMATS = ("png", "pdf", "svg")


def save_figure_atomic(fig, path: str | Path, *, dpi: int = 120) -> None:
    """Write ``fig`` through a temporary file and a rename (a kill never leaves half an image); close it. The format
    follows the name's suffix (``.pdf``, ``.svg``; PNG otherwise)."""
    import matplotlib.pyplot as plt

    suffix = Path(path).suffix.lower().lstrip(".")
    try:
        with atomic_file(path) as f:
            fig.savefig(f, dpi=dpi, format=suffix if suffix in FIGURE_FORMATS else "png")
    finally:
        plt.close(fig)
