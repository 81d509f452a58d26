"""Statistics over seeds, as the thesis reports them: mean +- the 90% confidence interval (Student t), and Welch's
t-test between two methods (both from ``scipy.stats``)."""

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
