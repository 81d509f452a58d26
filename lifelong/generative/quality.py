"""Sample-based distances between generated and real states (flattened, in whatever space they are given)."""

from __future__ import annotations

import torch


def _flat(x: torch.Tensor) -> torch.Tensor:
    return x.reshape(x.shape[0], -1).double()


def energy_distance(x: torch.Tensor, y: torch.Tensor) -> float:
    """Energy distance ``2 E|X-Y| - E|X-X'| - E|Y-Y'|`` (Szekely & Rizzo); 0 iff the distributions agree.

    Examples:
        >>> g = torch.Generator().manual_seed(0)
        >>> a, b = torch.randn(500, 2, generator=g), torch.randn(500, 2, generator=g)
        >>> energy_distance(a, b) < energy_distance(a, b + 2)
        True
    """
    x, y = _flat(x), _flat(y)
    xy = torch.cdist(x, y).mean()
    xx = torch.cdist(x, x).sum() / max(1, x.shape[0] * (x.shape[0] - 1))
    yy = torch.cdist(y, y).sum() / max(1, y.shape[0] * (y.shape[0] - 1))
    return float(2 * xy - xx - yy)


def nearest_neighbour_distance(x: torch.Tensor, y: torch.Tensor) -> float:
    """Mean Euclidean distance from each row of ``x`` to its nearest row of ``y``."""
    x, y = _flat(x), _flat(y)
    out = []
    for chunk in x.split(2048):
        out.append(torch.cdist(chunk, y).min(1).values)
    return float(torch.cat(out).mean())
