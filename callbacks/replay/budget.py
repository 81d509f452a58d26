"""The replay budget of the generative-replay strategies (thesis Algorithm 1, lines 4-6).

With replay ratio ``r`` and ``|D|`` trajectories in the current bucket, ``n = r |D| / (1 - r)`` trajectories are
replayed, spread evenly over the tasks the generator has seen; these helpers count trajectories and their lengths in
a flat step TensorDict.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict

from configs import OptionError
from configs.keys import LENGTH, TASK, TRAJECTORY


def replay_count(num_trajectories: int, ratio: float) -> int:
    """Trajectories to replay so that they make a fraction ``ratio`` of the augmented dataset: ``r |D| / (1 - r)``.

    Examples:
        >>> replay_count(100, 0.9), replay_count(3, 0.5), replay_count(10, 0.0)
        (900, 3, 0)
    """
    check_ratio(ratio)
    return round(ratio * num_trajectories / (1.0 - ratio))


def check_ratio(ratio: float) -> float:
    """The replay ratio, validated (``0 <= r < 1``, thesis section 2.4).

    Raises:
        OptionError: naming the bad value and the accepted range.
    """
    try:
        r = float(ratio)
    except (TypeError, ValueError):
        raise OptionError("replay_ratio", f"replay ratio must be a number in [0, 1), got {ratio!r}") from None
    if not 0.0 <= r < 1.0 or math.isnan(r):
        raise OptionError("replay_ratio", f"replay ratio must be in [0, 1) (0 <= r < 1; the thesis uses 0.9, its "
                                          f"ablation 0.5..0.9), got {ratio!r}")
    return r


def spread_evenly(n: int, k: int) -> list[int]:
    """``n`` items over ``k`` bins, as evenly as integers allow (the first ``n % k`` bins get one more).

    Examples:
        >>> spread_evenly(10, 3)
        [4, 3, 3]
    """
    if k <= 0:
        return []
    return [n // k + (1 if i < n % k else 0) for i in range(k)]


def trajectory_keys(td: TensorDict) -> torch.Tensor:
    """One integer per step identifying its trajectory across tasks (``task_id``, ``trajectory`` pairs)."""
    return td[TASK].long() * 1_000_000 + td[TRAJECTORY].long()


def trajectory_lengths(td: TensorDict) -> dict[int, int]:
    """The longest trajectory of every task in a flat step TensorDict (``length`` if present, else counted)."""
    out: dict[int, int] = {}
    keys = trajectory_keys(td)
    uniq, counts = torch.unique(keys, return_counts=True)
    for key, count in zip(uniq.tolist(), counts.tolist()):
        t = key // 1_000_000
        out[t] = max(out.get(t, 0), int(count))
    if LENGTH in td:
        for t in list(out):
            out[t] = max(out[t], int(td[LENGTH][td[TASK] == t].max()))
    return out


def num_trajectories(td: TensorDict) -> int:
    """Distinct trajectories in a flat step TensorDict (``|D|`` of Algorithm 1)."""
    return int(torch.unique(trajectory_keys(td)).numel()) if td.shape[0] else 0
