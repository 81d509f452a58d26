"""Making a bucket's replay in resumable chunks.

A replay plan (``(task, trajectories, length)`` per past task) becomes *units*, one generator call each: a state at
timestep ``j`` (window 1), a window of ``W`` frames starting at ``0, W, 2W, ..``, or, for CRIL, a whole rollout.
The units are generated in chunks; each chunk is seeded by its caller from ``(run seed, bucket, chunk)`` and written
to the bucket's folder, so a run killed mid-generation resumes from the chunks it finished and ends with the same
replay. The finished replay is kept beside a signature of what made it (plan, window, chunk size, generator), so a
resumed run re-firing the bucket start reads it back instead of generating again.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from callbacks.replay.artifacts import read_json, write_json
from configs.integrity import checked
from configs.keys import LENGTH, OBS, TASK, TIMESTEP, TRAJECTORY
from lifelong.data import load_tensordict, save_tensordict


def window_units(plan: Sequence[tuple[int, int, int]], window: int) -> TensorDict:
    """The generator calls a plan needs, one row per unit: task, timestep (window start), trajectory, length.

    With window 1 a unit is one state; with window ``W`` it is a window starting at ``0, W, 2W, ..``.
    Trajectory ids are numbered over the whole plan.
    """
    rows_t, rows_j, rows_k, rows_l = [], [], [], []
    traj = 0
    w = window
    for task, count, length in plan:
        starts = torch.arange(0, length, w)
        for _ in range(count):
            rows_t.append(torch.full_like(starts, task))
            rows_j.append(starts)
            rows_k.append(torch.full_like(starts, traj))
            rows_l.append(torch.full_like(starts, length))
            traj += 1
    if not rows_t:
        empty = torch.zeros(0, dtype=torch.long)
        return TensorDict({TASK: empty, TIMESTEP: empty, TRAJECTORY: empty, LENGTH: empty}, batch_size=[0])
    return TensorDict({TASK: torch.cat(rows_t), TIMESTEP: torch.cat(rows_j), TRAJECTORY: torch.cat(rows_k),
                       LENGTH: torch.cat(rows_l)}, batch_size=[sum(r.numel() for r in rows_t)])


def flatten_units(obs: torch.Tensor, units: TensorDict) -> TensorDict:
    """Generated units -> flat states; windows are cut at their trajectory's length."""
    if obs.dim() == 2:  # one state per unit
        return TensorDict({OBS: obs, TASK: units[TASK].clone(), TIMESTEP: units[TIMESTEP].clone(),
                           TRAJECTORY: units[TRAJECTORY].clone()}, batch_size=[obs.shape[0]])
    n, w, _ = obs.shape
    ts = units[TIMESTEP][:, None] + torch.arange(w)[None, :]
    keep = ts < units[LENGTH][:, None]
    def rep(x):
        return x[:, None].expand(n, w)[keep]
    return TensorDict({OBS: obs[keep], TASK: rep(units[TASK]), TIMESTEP: ts[keep],
                       TRAJECTORY: rep(units[TRAJECTORY])}, batch_size=[int(keep.sum())])


def finished_replay(folder: Path, signature: Mapping[str, Any]) -> TensorDict | None:
    """The replay already made in ``folder`` by the same ``signature`` (a resumed run), else None."""
    done, done_sig = folder / "replay", folder / "replay.json"
    if done.is_dir() and done_sig.is_file() and read_json(done_sig) == signature:
        return load_tensordict(checked(done))
    return None


def generate_in_chunks(folder: Path, signature: Mapping[str, Any], units: TensorDict, *, chunk: int,
                       make: Callable[[TensorDict, int], TensorDict], desc: str, progress: bool) -> TensorDict:
    """Every replayed state of ``units``, made ``chunk`` units at a time and kept as ``folder/replay``.

    Args:
        folder: the bucket's folder; chunks are written to ``folder/replay-chunks/`` while they are made.
        signature: what makes this replay (a chunk folder of another signature is discarded).
        units: the generator calls (:func:`window_units`).
        chunk: units per chunk.
        make: ``make(units_of_chunk, chunk_index) -> states`` (labelled flat states).
        desc: the progress bar's label.
        progress: whether to show the progress bar.

    Returns:
        The flat replayed states of all chunks, in order.
    """
    done, done_sig = folder / "replay", folder / "replay.json"
    work = folder / "replay-chunks"
    work.mkdir(exist_ok=True)
    sig_path = work / "plan.json"
    if not sig_path.is_file() or read_json(sig_path) != signature:
        shutil.rmtree(work)
        work.mkdir()
        write_json(sig_path, signature)
    parts = []
    starts = range(0, units.shape[0], chunk)
    for c, start in enumerate(tqdm(starts, desc=desc, unit="chunk", disable=not progress, leave=False)):
        path = work / f"chunk-{c:05d}"
        if path.is_dir():
            parts.append(load_tensordict(checked(path)))
            continue
        states = make(units[start : start + chunk], c)
        save_tensordict(states, path)
        parts.append(states)
    out = torch.cat(parts, 0)
    save_tensordict(out, done)
    write_json(done_sig, signature)
    shutil.rmtree(work)  # the chunks are in the replay now
    return out
