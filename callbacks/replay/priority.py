"""Prioritised generative replay: more of the replay budget for the past tasks the learner is losing.

The thesis' t-DGR spreads its ``n = r |D| / (1 - r)`` replayed trajectories evenly over the past tasks. With
``priority: drift`` the same ``n`` are dealt out by weights that follow how far the learner has drifted from what it
did on each task when it last learned it:

* **probe** (at the end of every bucket, after the generator is trained): for each task in the bucket's data,
  ``priority_states`` states are sampled from the new generator and labelled with the learner's actions, the
  learner as it stands then (it has just learned the task). Probes of the other tasks are carried over, so every
  seen task has one: the states its own last bucket's generator made and the actions its own last bucket's learner
  took on them.
* **signal** (at the next bucket start): a task's drift is the mean squared difference between the learner's
  actions now and the probe's labels, on the probe's states: the behavioural-cloning loss of the current learner
  against its former self, exactly what replay is there to keep low.
* **weights**: ``w = softmax(drift / (temperature * mean drift))`` (uniform when nothing has drifted); a
  temperature of a few gives nearly even weights, a small one nearly all to the task that drifted most. Counts are
  ``n w`` rounded by largest remainders, so they add up to ``n`` exactly.

Why this does not leak evaluation results into training: the signal is computed from generated states and the
learner's own past actions only. It reads no success rate, runs no rollout in an environment, and uses no real
data of a past task (nothing a generative-replay method may not keep): the probe states come from the generator
that t-DGR keeps anyway, the labels from the learner it keeps anyway. The task just learned has drifted by nothing
yet at the next bucket start; the softmax still gives it a share (``exp(0)`` against ``exp(drift / mean)``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import torch
from tensordict import TensorDict

from configs import OptionError
from configs.keys import ACTION, OBS, TASK

__all__ = ["PRIORITIES", "allocate", "check_priority", "drift", "priority_weights"]

PRIORITIES: tuple[str, ...] = ("uniform", "drift")


def check_priority(priority: str, temperature: float, states: int) -> tuple[str, float, int]:
    """The priority options, validated (naming the bad value and what is accepted)."""
    if priority not in PRIORITIES:
        raise OptionError("priority", f"priority must be one of {', '.join(PRIORITIES)}, got {priority!r}")
    bad_temperature = OptionError("priority_temperature",
                                  f"priority_temperature must be a positive number, got {temperature!r}")
    try:
        t = float(temperature)
    except (TypeError, ValueError):
        raise bad_temperature from None
    if not t > 0 or math.isinf(t):
        raise bad_temperature
    if isinstance(states, bool) or not isinstance(states, int) or states < 1:
        raise OptionError("priority_states", f"priority_states must be a positive integer, got {states!r}")
    return priority, t, states


def priority_weights(signal: Mapping[int, float], temperature: float) -> dict[int, float]:
    """``softmax(signal / (temperature * mean signal))`` over the tasks (uniform when every signal is 0).

    Examples:
        >>> w = priority_weights({0: 0.0, 1: 0.0}, 1.0); (w[0], w[1])
        (0.5, 0.5)
        >>> w = priority_weights({0: 0.1, 1: 0.3}, 1.0); round(w[1] / w[0], 3)  # exp((0.3 - 0.1) / 0.2)
        2.718
    """
    tasks = sorted(signal)
    if not tasks:
        return {}
    values = torch.tensor([float(signal[t]) for t in tasks], dtype=torch.float64)
    scale = float(values.mean()) * float(temperature)
    if scale <= 0:
        return {t: 1.0 / len(tasks) for t in tasks}
    w = torch.softmax(values / scale, dim=0)
    return {t: float(x) for t, x in zip(tasks, w)}


def allocate(n: int, weights: Mapping[int, float]) -> dict[int, int]:
    """``n`` trajectories dealt out by ``weights`` (largest remainders; the counts add up to ``n``).

    Ties in the remainders go to the task listed first (the lower task id).

    Examples:
        >>> allocate(10, {0: 0.5, 1: 0.3, 2: 0.2})
        {0: 5, 1: 3, 2: 2}
        >>> allocate(10, {0: 1 / 3, 1: 1 / 3, 2: 1 / 3})  # the even spread
        {0: 4, 1: 3, 2: 3}
    """
    tasks = sorted(weights)
    if not tasks:
        return {}
    total = sum(weights.values())
    exact = [n * weights[t] / total for t in tasks]
    counts = [math.floor(x) for x in exact]
    order = sorted(range(len(tasks)), key=lambda i: (-(exact[i] - counts[i]), i))
    for i in order[: n - sum(counts)]:
        counts[i] += 1
    return dict(zip(tasks, counts))


def drift(act, probes: Mapping[int, TensorDict]) -> dict[int, float]:
    """Per task, the mean squared difference between ``act(obs, task)`` and the probe's labels."""
    out = {}
    for t, probe in sorted(probes.items()):
        actions = act(probe[OBS], probe[TASK])
        out[t] = float(((actions.float() - probe[ACTION].float()) ** 2).sum(-1).mean())
    return out


def merge_probes(previous: Mapping[int, TensorDict], fresh: Mapping[int, TensorDict]) -> dict[int, TensorDict]:
    """The probes after a bucket: the fresh ones of its tasks, the previous ones of the others."""
    return {**previous, **fresh}


def pack(probes: Mapping[int, TensorDict]) -> dict[str, dict[str, torch.Tensor]]:
    """A torch-saveable form (``{task: {key: tensor}}``)."""
    return {str(t): {k: v for k, v in td.items()} for t, td in sorted(probes.items())}


def unpack(data: Mapping[str, Mapping[str, torch.Tensor]]) -> dict[int, TensorDict]:
    """The inverse of :func:`pack`."""
    out = {}
    for t, fields in data.items():
        n = next(iter(fields.values())).shape[0]
        out[int(t)] = TensorDict(dict(fields), batch_size=[n])
    return out


def describe(weights: Mapping[int, float], counts: Mapping[int, int], names: Sequence[str]) -> str:
    """One line for the run log: ``hammer 0.21 (19), push-wall 0.12 (11), ...``."""
    return ", ".join(f"{names[t] if t < len(names) else t} {weights[t]:.2f} ({counts[t]})" for t in sorted(weights))
