"""The replay-quality probe (the thesis' generation-quality figure): after every bucket, how well the generator
makes each task seen so far, measured on held-out real demonstrations.

The held-out demonstrations are collected with their own seeds (``quality_seed`` plus the run's data seed), never
trained on. Each bucket adds one row per task to ``replay_quality.json`` in the run folder and redraws
``replay_quality.png``; the metrics are also logged as ``replay/<metric>/task_<t>`` and ``replay/<metric>/average``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from tensordict import TensorDict

from callbacks.replay.artifacts import write_json
from callbacks.replay.budget import trajectory_keys
from callbacks.replay.plots import NON_METRICS, plot_replay_quality
from configs.keys import OBS, TASK, TIMESTEP
from lifelong.data import derive_seed

if TYPE_CHECKING:
    from lifelong.generative import Generator

QUALITY_FILE = "replay_quality.json"
QUALITY_PLOT = "replay_quality.png"


def heldout_demonstrations(run: Path | None, task_name: str, task: int, *, demos: int, seed: int) -> TensorDict:
    """``demos`` held-out expert demonstrations of one task, with the run's data settings (``config.yaml``).

    Args:
        run: the run folder (its ``config.yaml`` gives ``data.max_steps``, ``data.seed`` and ``data.cache_dir``).
        task_name: the Meta-World task.
        task: its task id in the stream (set on every step).
        demos: how many demonstrations.
        seed: the base seed of the held-out demonstrations (the run's data seed is added).
    """
    from configs import load_yaml
    from envs.metaworld import collect_demonstrations

    data: dict[str, Any] = {}
    if run is not None and (run / "config.yaml").is_file():
        data = load_yaml(run / "config.yaml").get("data", {}) or {}
    td = collect_demonstrations(task_name, n=demos, max_steps=int(data.get("max_steps", 200)),
                                seed=seed + int(data.get("seed", 0)), workers=1,
                                cache_dir=data.get("cache_dir"), progress=False)
    td = td.clone()
    td.set(TASK, torch.full(td.shape, task, dtype=torch.long))
    return td


def beyond_length_quality(gen: Generator, real: TensorDict, own: int, longest: int, *, seed: int,
                          tail: int = 5, samples: int = 256) -> dict[str, float]:
    """What the generator replays at timesteps a task's own demonstrations never reach.

    With ``replay_length: global`` a past task is replayed at every ``j < L`` (``L``: the longest trajectory
    seen so far), but its demonstrations end at success, at ``own <= L`` steps. This samples ``samples`` states
    at ``j`` spread over ``[own, L)`` and measures their energy distance to the task's last real states (the
    last ``tail`` steps of each held-out demonstration), beside the distance of states sampled at those last
    real timesteps (what the quality probe already sees). Only timestep-conditioned generators of single
    states (t-DGR, window 1); ``{}`` otherwise or when ``own >= L``.

    Returns:
        ``beyond_length_energy``, ``last_steps_energy`` and ``beyond_length_steps`` (``L - own``).
    """
    if own >= longest or not gen.cfg.timestep_conditioned or gen.cfg.window != 1:
        return {}
    keys = trajectory_keys(real)
    _, inverse, counts = torch.unique(keys, return_inverse=True, return_counts=True)
    last = real[real[TIMESTEP].long() >= counts[inverse] - tail]
    task = int(real[TASK][0])
    steps = torch.linspace(own, longest - 1, samples).round().long()
    beyond = TensorDict({TIMESTEP: steps, TASK: torch.full_like(steps, task)}, batch_size=[samples])
    at_last = TensorDict({TIMESTEP: last[TIMESTEP].long(), TASK: torch.full_like(last[TIMESTEP].long(), task)},
                         batch_size=last.shape)
    raw = last[OBS].float().reshape(last.shape[0], -1).cpu()
    fake_beyond = gen.sample(condition=beyond, seed=derive_seed(seed, "beyond"))[OBS].float().cpu()
    fake_last = gen.sample(condition=at_last, seed=derive_seed(seed, "last"))[OBS].float().cpu()
    from lifelong.generative.quality import energy_distance

    return {"beyond_length_energy": energy_distance(fake_beyond.reshape(samples, -1), raw),
            "last_steps_energy": energy_distance(fake_last.reshape(last.shape[0], -1), raw),
            "beyond_length_steps": float(longest - own)}


def probe(gen: Generator, tasks: Sequence[int], *, bucket: int, names: Sequence[str],
          heldout: Callable[[int], TensorDict], model_format: Callable[[TensorDict], TensorDict],
          lengths: Mapping[int, int], beyond_length: bool, seed: Callable[..., int]) -> list[dict[str, Any]]:
    """One quality row per task: ``bucket`` (1-based), ``task``, ``task_name`` and the generator's metrics.

    Args:
        gen: the generator after the bucket.
        tasks: the tasks seen so far.
        bucket: the 1-based bucket number recorded in every row.
        names: task names by task id.
        heldout: ``heldout(task)`` -> held-out real steps of that task.
        model_format: held-out steps -> what the generator models (states, windows or start states).
        lengths: the longest trajectory of every task seen so far.
        beyond_length: whether to add :func:`beyond_length_quality` (``replay_length: global``).
        seed: ``seed(what, task)`` -> the seed of that measurement.
    """
    rows = []
    longest = max(lengths.values()) if lengths else 0
    for t in tasks:
        real = heldout(t)
        with torch.no_grad():
            q = gen.replay_quality(model_format(real), seed=seed("quality", t))
            if beyond_length:
                q.update(beyond_length_quality(gen, real, lengths.get(t, longest), longest, seed=seed("beyond", t)))
        q = {m: float(v) for m, v in q.items() if m != "num_samples"}
        rows.append({"bucket": bucket, "task": t, "task_name": names[t], **q})
    return rows


def quality_logs(rows: Sequence[Mapping[str, Any]]) -> dict[str, float]:
    """``replay/<metric>/task_<t>`` of every row, then ``replay/<metric>/average`` over the tasks reporting it."""
    logs: dict[str, float] = {}
    for r in rows:
        for m, v in r.items():
            if m not in NON_METRICS:
                logs[f"replay/{m}/task_{r['task']}"] = v
    for m in dict.fromkeys(m for r in rows for m in r):  # averages over the tasks that report the metric
        if m not in NON_METRICS:
            have = [r[m] for r in rows if m in r]
            logs[f"replay/{m}/average"] = sum(have) / len(have)
    return logs


def write_quality(run: Path, records: Sequence[Mapping[str, Any]], names: Sequence[str], *, strategy: str,
                  backbone: str, demos: int) -> None:
    """``replay_quality.json`` and ``replay_quality.png`` in the run folder, from every row so far."""
    write_json(run / QUALITY_FILE, {"strategy": strategy, "backbone": backbone,
                                    "heldout_demos_per_task": demos, "records": records})
    plot_replay_quality(run / QUALITY_PLOT, records, names, title=f"{strategy} ({backbone}): "
                        "replay quality on held-out demonstrations")
