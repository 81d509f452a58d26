"""The thesis' annotation ablations as dataset transforms: missing annotations and imprecise annotations."""

from __future__ import annotations

import numpy as np
import torch

from memory.data.reader import DemoDataset


def keep_annotated_fraction(ds: DemoDataset, fraction: float, *, seed: int) -> tuple[DemoDataset, float]:
    """Keep pairs on only a seeded fraction of the trajectories (thesis: missing-annotations ablation).

    Trajectories that lose their pairs are marked unannotated, so only the imitation loss trains on them.

    Args:
        ds: the dataset.
        fraction: in ``(0, 1]``; ``round(fraction * M)`` of the annotated trajectories keep their pairs (at least 1).
        seed: which ones.

    Returns:
        ``(dataset, realised_fraction)``, the fraction of all trajectories still annotated.
    """
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"annotated fraction must be in (0, 1], got {fraction}")
    m = len(ds)
    if fraction >= 1.0:
        return ds, float(ds.annotated.float().mean())
    candidates = torch.nonzero(ds.annotated).flatten()
    k = min(max(int(round(fraction * m)), 1), len(candidates))
    perm = torch.randperm(len(candidates), generator=torch.Generator().manual_seed(int(seed)))
    keep = torch.zeros(m, dtype=torch.bool)
    keep[candidates[perm[:k]]] = True
    pairs = ds.pairs[keep[ds.pairs[:, 0]]] if len(ds.pairs) else ds.pairs
    realised = float(keep.float().mean())
    return ds.with_pairs(pairs, keep, annotated_fraction=realised), realised


def perturb_pairs(
    ds: DemoDataset, sigma: float, *, seed: int, perturb_q: bool = False
) -> tuple[DemoDataset, dict[str, float]]:
    """Perturb the pair endpoints by rounded Gaussian noise (thesis: imprecise-annotations ablation).

    ``p' = clip(round(p + N(0, sigma)), 0, q')`` where ``q' = q``, or, with ``perturb_q``,
    ``q' = clip(round(q + N(0, sigma)), 0, T - 1)``; so ``0 <= p' <= q' < T`` always holds. Duplicates that the
    rounding creates are merged.

    Returns:
        ``(dataset, stats)`` with the mean and standard deviation of the realised shift of p (before clipping, and
        after), and the fraction of pairs that changed.
    """
    if sigma < 0:
        raise ValueError(f"annotation noise sigma must be >= 0, got {sigma}")
    if sigma == 0 or len(ds.pairs) == 0:
        return ds, {"p_shift_mean": 0.0, "p_shift_std": 0.0, "changed": 0.0}
    gen = np.random.default_rng(int(seed))
    table = ds.pairs.numpy().copy()
    traj, p, q = table[:, 0], table[:, 1].astype(np.float64), table[:, 2].astype(np.float64)
    lengths = ds.lengths.numpy()[traj]
    raw_p = np.rint(p + gen.normal(0.0, sigma, len(p)))
    if perturb_q:
        q_new = np.clip(np.rint(q + gen.normal(0.0, sigma, len(q))), 0, lengths - 1)
    else:
        q_new = q
    p_new = np.clip(raw_p, 0, q_new)
    out = np.stack([traj, p_new.astype(np.int64), q_new.astype(np.int64)], axis=1)
    changed = float(((out[:, 1] != table[:, 1]) | (out[:, 2] != table[:, 2])).mean())
    out = np.unique(out, axis=0)
    stats = {
        "p_shift_mean": float((raw_p - p).mean()),
        "p_shift_std": float((raw_p - p).std()),
        "p_clipped_shift_mean": float((p_new - p).mean()),
        "changed": changed,
    }
    return ds.with_pairs(torch.from_numpy(out), ds.annotated, annotation_noise=float(sigma)), stats
