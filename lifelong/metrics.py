"""Continual World metrics on a success matrix (thesis section 2.5.2; Wolczyk et al. 2021).

The success matrix ``S`` has one row per evaluation point and one column per task of the benchmark: row 0 is the
learner before any training, row ``b`` (1-based) the learner after bucket ``b``. For a stream with hard task
boundaries, ``bucket_tasks[b - 1]`` is the task trained in bucket ``b``; on CW20 a task appears twice and each
appearance is a stream position of its own.

* average success: ``S = mean_k S[N, k]`` over the benchmark's tasks (CW20: its 10 unique tasks).
* forgetting: ``F_i = s_i(i) - s_i(N)`` for each stream position ``i``, averaged.
* forward transfer: ``FT_i = (D_i - D_i^ref) / (1 - D_i^ref)`` with ``D_i = (s_i(i) + s_i(i - 1)) / 2`` and
  ``D_i^ref = s_i^ref / 2``, where ``s_i^ref`` is the success of a single-task reference run on that task.
  The reference code's fixed ``s^ref = 0.5`` is reported only under the explicit name
  ``forward_transfer_fixed_ref_0.5``.

Forgetting and forward transfer are not defined on blurry streams (``bucket_tasks=None``): only average success
is reported there.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from configs.stats import mean_ci90

if TYPE_CHECKING:
    from lifelong.strategy import EvalColumn
    from lifelong.stream import Stream

FIXED_REFERENCE = 0.5


def _check_matrix(matrix: np.ndarray, bucket_tasks: Sequence[int] | None) -> np.ndarray:
    m = np.asarray(matrix, dtype=float)
    if m.ndim != 2 or m.shape[0] < 2:
        raise ValueError(f"success matrix must be [num_buckets + 1, num_tasks] with at least 2 rows, got {m.shape}")
    if np.isnan(m).any() or (m < 0).any() or (m > 1).any():
        raise ValueError("success matrix entries must be rates in [0, 1]")
    if bucket_tasks is not None:
        if len(bucket_tasks) != m.shape[0] - 1:
            raise ValueError(f"{len(bucket_tasks)} bucket tasks for a matrix of {m.shape[0] - 1} buckets")
        bad = [t for t in bucket_tasks if not 0 <= t < m.shape[1]]
        if bad:
            raise ValueError(f"bucket tasks {bad} out of range for {m.shape[1]} tasks")
    return m


def forgetting(matrix: np.ndarray, bucket_tasks: Sequence[int]) -> np.ndarray:
    """``F_i = s_i(i) - s_i(N)`` for every stream position ``i`` (1-based bucket ``i`` trains ``bucket_tasks[i-1]``)."""
    m = _check_matrix(matrix, bucket_tasks)
    return np.array([m[i + 1, k] - m[-1, k] for i, k in enumerate(bucket_tasks)])


def forward_transfer(matrix: np.ndarray, bucket_tasks: Sequence[int], reference: Sequence[float]) -> np.ndarray:
    """``FT_i`` for every stream position, against per-task reference success ``reference[k]``.

    A reference of 1 would make the denominator ``1 - 1/2`` = 0.5, never zero, so every ``FT_i`` is finite.
    """
    m = _check_matrix(matrix, bucket_tasks)
    ref = np.asarray(reference, dtype=float)
    if ref.shape != (m.shape[1],):
        raise ValueError(f"reference must hold one success rate per task ({m.shape[1]}), got shape {ref.shape}")
    out = []
    for i, k in enumerate(bucket_tasks):
        d = (m[i + 1, k] + m[i, k]) / 2
        d_ref = ref[k] / 2
        out.append((d - d_ref) / (1 - d_ref))
    return np.array(out)


def cw_metrics(
    matrix: np.ndarray,
    bucket_tasks: Sequence[int] | None,
    reference: Sequence[float] | None = None,
    *,
    task_names: Sequence[str] | None = None,
) -> dict[str, Any]:
    """All Continual World metrics of one run.

    Args:
        matrix: success matrix ``[num_buckets + 1, num_tasks]`` (row 0 before training).
        bucket_tasks: the task trained in each bucket, or ``None`` for a blurry stream.
        reference: single-task reference success per task; ``None`` leaves ``forward_transfer`` out
            (``forward_transfer_reference`` then says ``"missing"``).
        task_names: names for the per-task entries.

    Returns:
        A JSON-ready dict: ``average_success``, ``final_success`` (per task), and for hard-boundary streams
        ``forgetting``, ``forgetting_per_position``, ``forward_transfer`` (if a reference is given),
        ``forward_transfer_per_position`` and ``forward_transfer_fixed_ref_0.5``.

    Examples:
        >>> m = np.array([[0.0, 0.0], [1.0, 0.0], [0.2, 0.8]])
        >>> r = cw_metrics(m, [0, 1], reference=[0.8, 0.8])
        >>> round(r["average_success"], 3), round(r["forgetting"], 3)
        (0.5, 0.4)
    """
    m = _check_matrix(matrix, bucket_tasks)
    names = list(task_names) if task_names is not None else [str(k) for k in range(m.shape[1])]
    out: dict[str, Any] = {
        "average_success": float(m[-1].mean()),
        "final_success": {n: float(v) for n, v in zip(names, m[-1])},
        "num_buckets": int(m.shape[0] - 1),
        "num_tasks": int(m.shape[1]),
    }
    if bucket_tasks is None:
        out["boundaries"] = "blurry: forgetting and forward transfer are not defined"
        return out
    f = forgetting(m, bucket_tasks)
    out["forgetting"] = float(f.mean())
    out["forgetting_per_position"] = [float(v) for v in f]
    fixed = forward_transfer(m, bucket_tasks, [FIXED_REFERENCE] * m.shape[1])
    out["forward_transfer_fixed_ref_0.5"] = float(fixed.mean())
    if reference is None:
        out["forward_transfer_reference"] = "missing"
    else:
        ft = forward_transfer(m, bucket_tasks, reference)
        out["forward_transfer"] = float(ft.mean())
        out["forward_transfer_per_position"] = [float(v) for v in ft]
        out["forward_transfer_reference"] = {n: float(v) for n, v in zip(names, reference)}
    return out


def aggregate_seeds(runs: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, float]]:
    """Mean and 90% CI over seeds of every scalar metric that all runs report."""
    if not runs:
        raise ValueError("no runs to aggregate")
    keys = [k for k, v in runs[0].items() if isinstance(v, (int, float)) and not isinstance(v, bool)]
    keys = [k for k in keys if all(isinstance(r.get(k), (int, float)) for r in runs)]
    return {k: mean_ci90([float(r[k]) for r in runs]) for k in keys}


def position_columns(strategies: Sequence[Any], stream: Stream) -> tuple[EvalColumn, ...] | None:
    """The success matrix's columns where a strategy makes each stream position a column of its own
    (``Strategy.eval_columns``: PackNet on CW20, N = 20); None where the columns are the stream's tasks.

    Raises:
        ValueError: two strategies define different columns, or the columns miss or repeat a stream position.
    """
    found = [tuple(c) for s in strategies if (c := s.eval_columns(stream)) is not None]
    if len(set(found)) > 1:
        raise ValueError("two strategies define different evaluation columns")
    columns = found[0] if found else None
    if columns is not None and sorted(c.position for c in columns) != list(range(stream.num_buckets)):
        raise ValueError("evaluation columns must stand for every stream position exactly once")
    return columns


def metrics_by_columns(matrix: np.ndarray, stream: Stream, columns: Sequence[EvalColumn] | None,
                       reference: Sequence[float] | None) -> dict[str, Any]:
    """:func:`cw_metrics` of a success matrix whose columns are the stream's tasks or, with
    ``columns``, its positions (each position's reference that of its task), with ``task_names`` (the column labels)
    and ``bucket_tasks`` (the column each bucket trains)."""
    bucket_tasks, names = stream.bucket_tasks, list(stream.task_names)
    if columns is not None:  # every position is a task of its own (e.g. PackNet on CW20: N = 20)
        by_position = {c.position: j for j, c in enumerate(columns)}
        bucket_tasks = [by_position[i] for i in range(stream.num_buckets)]
        reference = [reference[c.task] for c in columns] if reference is not None else None
        names = [c.name for c in columns]
    out = cw_metrics(matrix, bucket_tasks, reference, task_names=names)
    out["task_names"] = names
    out["bucket_tasks"] = None if bucket_tasks is None else [int(t) for t in bucket_tasks]
    return out
