"""Heatmaps of the learned attention of every head beside the expert matrix E (thesis appendix figures), and
learning curves of one or more runs (the thesis' success and loss curves).

The maps are exactly what :class:`memory.attention.AttentionCapture` records (softmax probabilities, query rows,
key columns, tokens ``o_0, a_0, o_1, ...``), cut to the trajectory's real ``2T`` tokens.

Examples:
    >>> plot_attention(maps, expert, length=20, path="attention.png",  # doctest: +SKIP
    ...                title="hallway, attention-tuner")
    >>> plot_curves({"AttentionTuner": "runs/at", "vanilla": "runs/v"}, "curves.png")  # doctest: +SKIP

From the shell: ``python -m memory.plots RUN_DIR [RUN_DIR ...] --out curves.png``.
"""

from __future__ import annotations

import csv
import math
import sys
from collections.abc import Mapping
from pathlib import Path

import torch
from torch import Tensor

from callbacks.plots import save_figure_atomic
from configs.cli import CommandParser


def plot_attention(
    maps: Mapping[tuple[int, int], Tensor],
    expert: Tensor,
    *,
    length: int,
    path: str | Path,
    title: str = "",
) -> Path:
    """One figure: a row per layer, a column per head, and E in the last column.

    Args:
        maps: ``{(layer, head): [2T', 2T']}`` attention of one trajectory (``T' >= length``; padding is cut off).
        expert: ``[2T', 2T']`` expert matrix of the same trajectory.
        length: its number of real steps ``T``.
        path: the PNG to write.
        title: figure title.

    Returns:
        ``path``.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    n = 2 * int(length)
    layers = sorted({l for l, _ in maps})
    heads = sorted({h for _, h in maps})
    fig, axes = plt.subplots(
        len(layers), len(heads) + 1, figsize=(3.2 * (len(heads) + 1), 3.0 * len(layers)), squeeze=False
    )
    ticks = list(range(0, n, max(2, 2 * (n // 20))))
    labels = [f"o{t // 2}" for t in ticks]
    for r, l in enumerate(layers):
        for c, h in enumerate(heads):
            ax = axes[r][c]
            a = maps.get((l, h))
            if a is None:
                ax.axis("off")
                continue
            ax.imshow(a[:n, :n].float().numpy(), cmap="viridis", vmin=0.0, vmax=1.0, interpolation="nearest")
            ax.set_title(f"layer {l + 1}, head {h + 1}", fontsize=9)
        ax = axes[r][-1]
        ax.imshow(expert[:n, :n].float().numpy(), cmap="viridis", vmin=0.0, vmax=1.0, interpolation="nearest")
        ax.set_title("expert E", fontsize=9)
        for ax in axes[r]:
            ax.set_xticks(ticks, labels, fontsize=6, rotation=90)
            ax.set_yticks(ticks, labels, fontsize=6)
            ax.set_xlabel("key", fontsize=7)
            ax.set_ylabel("query", fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure_atomic(fig, path, dpi=110)
    return path


# (column in logs/csv/metrics.csv, panel title); the step-level losses are logged every log_every_n_steps.
CURVES = (
    ("eval/success", "success rate (rollouts during training)"),
    ("loss/il_step", "imitation loss (NLL)"),
    ("loss/memory_step", "memory loss (BCE against E)"),
    ("val/acc", "held-out action accuracy"),
)


def read_curves(run_dir: str | Path) -> dict[str, list[tuple[int, float]]]:
    """The logged curves of one run: ``{column: [(global step, value), ...]}`` from its ``logs/csv/metrics.csv``.

    Raises:
        FileNotFoundError: the run folder has no CSV log.
    """
    path = Path(run_dir) / "logs" / "csv" / "metrics.csv"
    if not path.is_file():
        raise FileNotFoundError(f"{run_dir} has no logs/csv/metrics.csv (is it a memory.fit run folder?)")
    curves: dict[str, dict[int, float]] = {column: {} for column, _ in CURVES}
    with path.open(newline="") as f:
        for row in csv.DictReader(f):
            for column in curves:
                value = row.get(column)
                if value not in (None, "") and row.get("step") not in (None, ""):
                    # a resumed run rewrites a step: keep the last
                    curves[column][int(float(row["step"]))] = float(value)
    return {column: sorted(points.items()) for column, points in curves.items()}


def plot_curves(runs: Mapping[str, str | Path], path: str | Path, *, title: str = "",
                marks: Mapping[str, int] | None = None) -> Path:
    """Success rate, imitation loss, memory loss and held-out accuracy against the training step, one line per run.

    Args:
        runs: ``{label: run folder}``; e.g. AttentionTuner and vanilla runs of one task. Labels that differ only in
            their last word (``"vanilla s1"``, ``"vanilla s2"``) share a colour and differ in line style.
        path: the PNG to write.
        title: figure title.
        marks: ``{label: step}`` drawn as dotted vertical lines on every panel (e.g. the step whose weights a
            ``train.select=val-loss`` run evaluated).

    Returns:
        ``path``.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    logged = {label: read_curves(run_dir) for label, run_dir in runs.items()}  # every folder checked before drawing
    fig, axes = plt.subplots(1, len(CURVES), figsize=(4.0 * len(CURVES), 3.2), squeeze=False)
    # Labels "<method> <seed>" that share everything before their last word share a colour (one per method).
    groups = list(dict.fromkeys(label.rsplit(" ", 1)[0] for label in runs))
    by_group = len(groups) < len(runs)
    seen: dict[str, int] = {}
    for i, (label, curves) in enumerate(logged.items()):
        group = label.rsplit(" ", 1)[0]
        k = seen[group] = seen.get(group, 0) + 1
        style = {"color": f"C{groups.index(group) if by_group else i}",
                 "linestyle": ("-", "--", ":", "-.")[(k - 1) % 4] if by_group else "-"}
        for ax, (column, _) in zip(axes[0], CURVES):
            points = [(s, v) for s, v in curves[column] if math.isfinite(v)]
            if points:
                ax.plot(*zip(*points), label=label, lw=1.1, marker="o" if column == "eval/success" else None, ms=3,
                        alpha=0.85, **style)
    for label, step in (marks or {}).items():
        for ax in axes[0]:
            if ax.lines:
                ax.axvline(step, color="0.35", linestyle=":", lw=1.0, label=label)
    for ax, (column, name) in zip(axes[0], CURVES):
        if not ax.lines:  # e.g. no rollouts during training when eval.every_n_epochs is 0 (the smoke preset)
            ax.text(0.5, 0.5, f"{column} not logged", ha="center", va="center", fontsize=8, color="0.4",
                    transform=ax.transAxes)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("training step", fontsize=8)
        ax.tick_params(which="both", labelsize=7)
        if column.startswith("loss/") and any(v > 0 for line in ax.lines for v in line.get_ydata()):
            ax.set_yscale("log")  # not where every value is 0 (the memory loss of a run without pairs)
        if column in ("eval/success", "val/acc"):
            ax.set_ylim(-0.02, 1.02)
    with_lines = [ax for ax in axes[0] if ax.lines]
    if (len(runs) > 1 or marks) and with_lines:
        with_lines[0].legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure_atomic(fig, path)
    return path


def main(argv: list[str] | None = None) -> int:
    """``python -m memory.plots RUN_DIR [RUN_DIR ...] --out curves.png``: the learning curves of runs side by side."""
    p = CommandParser(
        prog="python -m memory.plots",
        description="Learning curves (success during training, losses, held-out accuracy) of memory.fit runs.",
        epilog="example: python -m memory.plots runs/hallway-at runs/hallway-vanilla --out hallway.png",
    )
    p.add_argument("runs", nargs="+", metavar="RUN_DIR", help="memory.fit run folders")
    p.add_argument("--labels", default=None, help="comma-separated line labels (default: the folder names)")
    p.add_argument("--out", default="curves.png", help="the figure to write, .png, .pdf or .svg (default: curves.png)")
    p.add_argument("--title", default="", help="figure title")
    args = p.parse_args(argv)
    labels = args.labels.split(",") if args.labels else [Path(r).name for r in args.runs]
    if len(labels) != len(args.runs):
        print(f"memory.plots: error: {len(labels)} labels for {len(args.runs)} run folders", file=sys.stderr)
        return 2
    if len(set(labels)) < len(labels):  # one line a label: a repeated one would draw one run in place of two
        twice = sorted({x for x in labels if labels.count(x) > 1})[0]
        print(f"memory.plots: error: the label {twice!r} names two runs; give each run its own (--labels a,b)",
              file=sys.stderr)
        return 2
    if Path(args.out).is_dir():
        print(f"memory.plots: error: --out {args.out} is a folder; give the figure file to write", file=sys.stderr)
        return 2
    from callbacks.plots import FIGURE_FORMATS

    if Path(args.out).suffix.lower().lstrip(".") not in FIGURE_FORMATS:
        print(f"memory.plots: error: --out {args.out}: give a file name ending in "
              f"{', '.join('.' + f for f in FIGURE_FORMATS)} (the figure's format)", file=sys.stderr)
        return 2
    from configs import RunFolder, UsageError

    try:
        for run in args.runs:
            if (Path(run) / RunFolder.CONFIG).is_file():
                RunFolder(run).check_chapter("memory")
        out = plot_curves(dict(zip(labels, args.runs)), args.out, title=args.title)
    except (FileNotFoundError, UsageError) as err:
        print(f"memory.plots: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # the figure could not be written where --out says
        print(f"memory.plots: error: cannot write --out {args.out}: {err.strerror or err}", file=sys.stderr)
        return 2
    print(out)
    return 0


def expert_of(pairs: Tensor, length: int, *, self_pairs: bool, recall: str = "observations") -> Tensor:
    """The E that is drawn: :func:`memory.tokens.expert_matrix` of one trajectory (``recall`` as there)."""
    from memory.tokens import expert_matrix

    return expert_matrix(torch.as_tensor(pairs, dtype=torch.long).reshape(-1, 2), int(length), self_pairs=self_pairs,
                         recall=recall)


__all__ = ["expert_of", "plot_attention", "plot_curves", "read_curves"]


if __name__ == "__main__":
    sys.exit(main())
