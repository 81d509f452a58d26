"""Heatmaps of the learned attention of every head beside the expert matrix E (thesis appendix figures).

The maps are exactly what :class:`memory.attention.AttentionCapture` records (softmax probabilities, query rows,
key columns, tokens ``o_0, a_0, o_1, ...``), cut to the trajectory's real ``2T`` tokens.

Examples:
    >>> plot_attention(maps, expert, length=20, path="attention.png", title="hallway, attention-tuner")  # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import torch
from torch import Tensor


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
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path


def expert_of(pairs: Tensor, length: int, *, self_pairs: bool) -> Tensor:
    """The E that is drawn: :func:`memory.tokens.expert_matrix` of one trajectory."""
    from memory.tokens import expert_matrix

    return expert_matrix(torch.as_tensor(pairs, dtype=torch.long).reshape(-1, 2), int(length), self_pairs=self_pairs)


__all__ = ["expert_of", "plot_attention"]
