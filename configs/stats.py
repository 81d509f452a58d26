"""Statistics over seeds, as the thesis reports them: mean +- the 90% confidence interval (Student t), Welch's
t-test between two methods, and the paired t-test between two measures of the same runs (all from ``scipy.stats``)."""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import numpy as np


def mean_ci90(values: Sequence[float]) -> dict[str, float]:
    """Mean and half-width of the two-sided 90% confidence interval of the mean (Student t); ``ci90`` is NaN for
    one value.

    Examples:
        >>> r = mean_ci90([0.8, 0.9, 1.0])
        >>> round(r["mean"], 3), round(r["ci90"], 3)
        (0.9, 0.169)
    """
    from scipy import stats

    x = np.asarray(values, dtype=float)
    if x.size == 0:
        raise ValueError("no values to aggregate")
    mean = float(x.mean())
    if x.size == 1:
        return {"mean": mean, "ci90": float("nan"), "n": 1}
    sem = float(x.std(ddof=1)) / math.sqrt(x.size)
    return {"mean": mean, "ci90": float(stats.t.ppf(0.95, x.size - 1)) * sem, "n": int(x.size)}


def welch_p(a: Sequence[float], b: Sequence[float]) -> float | None:
    """Welch's two-sided t-test p-value; ``None`` with fewer than two values on a side, or when neither side
    varies and both are equal (0.0 when neither varies and they differ).

    Examples:
        >>> round(welch_p([0.1, 0.2, 0.3], [0.6, 0.7, 0.8]), 4)
        0.0036
    """
    from scipy import stats

    if len(a) < 2 or len(b) < 2:
        return None
    if np.std(a) == 0 and np.std(b) == 0:
        return None if float(np.mean(a)) == float(np.mean(b)) else 0.0
    with warnings.catch_warnings():  # scipy warns of precision loss on sides whose values agree to ~1e-16
        warnings.simplefilter("ignore", RuntimeWarning)
        return float(stats.ttest_ind(np.asarray(a, float), np.asarray(b, float), equal_var=False).pvalue)


def paired_p(a: Sequence[float], b: Sequence[float]) -> float | None:
    """The paired two-sided t-test p-value of two measures of the same runs, ``a[i]`` and ``b[i]`` from run ``i``
    (a run's first and second pass); ``None`` with fewer than two pairs, or when every difference is 0 (0.0 when
    the differences do not vary and are not 0).

    Examples:
        >>> round(paired_p([0.2, 0.5, 0.8], [0.15, 0.44, 0.76]), 4)
        0.0131
    """
    from scipy import stats

    if len(a) != len(b):
        raise ValueError(f"paired values need as many on each side, got {len(a)} and {len(b)}")
    if len(a) < 2:
        return None
    d = np.asarray(a, float) - np.asarray(b, float)
    if np.std(d) == 0:
        return None if float(d[0]) == 0.0 else 0.0
    return float(stats.ttest_rel(np.asarray(a, float), np.asarray(b, float)).pvalue)
