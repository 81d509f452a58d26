"""Datasets of demonstrations with memory dependency pairs: the format on disk, validation, ablations, generation.

A demonstration is a trajectory of observations and actions plus a set of memory dependency pairs ``(p, q)``,
``0 <= p <= q < T`` in 0-based timesteps: observation ``p`` is recalled to choose the action at ``q`` (thesis
chapter 3, "memory dependency pairs"). Conversion to token positions lives in :mod:`memory.tokens`, not here.

Format on disk (one folder, version 1)::

    DATASET/
      manifest.json        format, version, task, producer, env settings, obs shape/dtype, num_actions, counts,
                           generation settings, package versions, and for every array its file, dtype, shape, sha256
      observations.bin     [N, *obs_shape] obs_dtype   all steps of all trajectories, back to back (raw, row-major)
      actions.bin          [N] int64
      offsets.bin          [M] int64                   first step of trajectory i
      lengths.bin          [M] int64                   its number of steps T_i
      seeds.bin            [M] int64                   the env seed it was produced from (-1: unknown, e.g. human)
      success.bin          [M] bool
      annotated.bin        [M] bool                    whether trajectory i carries annotations (memory loss applies)
      pairs.bin            [K, 3] int64                rows (trajectory, p, q), sorted by trajectory
      annotations.json     optional side file of edits, merged on load (see below)

The raw ``.bin`` files map straight into :class:`tensordict.MemoryMappedTensor` (copy-on-write), so a 25 GB Memory
Gym dataset (84x84x3 frames) is read lazily, batch by batch. Steps are stored flat with offsets and
lengths, so trajectories of any length cost no padding on disk.

Editing pairs (the annotation tool) never rewrites the big files: :func:`set_trajectory_pairs` writes the new
pairs of one trajectory into ``annotations.json``, atomically (write a temporary file, ``fsync``, rename) and under
an exclusive ``fcntl`` lock on ``annotations.lock``, so two writers cannot lose each other's edits and a crash leaves
either the old or the new file. The loader merges it: a trajectory listed there takes its pairs from the side file
(``"pairs": null`` marks it unannotated). :func:`compact_annotations` folds the side file into ``pairs.bin``, and
:func:`append_trajectory` adds a trajectory (a demonstration recorded by hand); both commit by rewriting the manifest.

Examples:
    >>> ds = generate_dataset("hallway", n=100, seed=0, env_kwargs={"length": 5})  # doctest: +SKIP
    >>> batch = ds.collate([0, 1, 2])  # doctest: +SKIP
    >>> batch["observation"].shape  # [3, longest, 7, 7, 3]  # doctest: +SKIP
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import hashlib
import importlib
import importlib.metadata
import importlib.util
import json
import multiprocessing
import os
import shutil
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import MemoryMappedTensor, TensorDict

from envs import cache_root
from memory.tokens import RECALL_MODES

FORMAT = "longhorizon.memory.demonstrations"
VERSION = 1
ANNOTATIONS_FORMAT = "longhorizon.memory.annotations"
MANIFEST = "manifest.json"
ANNOTATIONS = "annotations.json"
ANNOTATIONS_LOCK = "annotations.lock"

# Seeds of generated trajectories and of evaluation trials come from disjoint ranges, so a policy is never evaluated
# on an episode it was trained on: trajectory i of a dataset with seed s uses env seed s * SEED_STRIDE + i, trial k
# of an evaluation of run seed r uses EVAL_SEED_BASE + r * SEED_STRIDE + k.
SEED_STRIDE = 1_000_000
EVAL_SEED_BASE = 10**12

# Batch keys, named in one place.
OBSERVATION = "observation"
ACTION = "action"
LENGTH = "length"
ANNOTATED = "annotated"
PAIRS = "pairs"  # padded [B, K_max, 2] (p, q), rows past pair_count are -1
PAIR_COUNT = "pair_count"
INDEX = "index"
RECALL_TOKENS = "recall_tokens"  # [B] bool: the task's pairs recall tokens, not only observations (memory.tokens)



@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """How to make demonstrations and environments of one task, by name (imported lazily, in the worker process).

    Attributes:
        producer: ``"module:function"`` called as ``fn(name, seed=..., env_kwargs=...)``, returning an object with
            ``observations [T, *obs]``, ``actions [T]``, ``pairs [K, 2]`` and ``success`` (``envs.ltmb.Episode``).
        make_env: ``"module:function"`` called as ``fn(name, **env_kwargs)``, a gymnasium env whose observation is
            the stored frame and whose last ``info`` says ``success``.
        name: the task name those functions take.
        embedder: the observation embedder of the model (``memory.model.build_model`` kind).
        settings: optional ``"module:function"`` called as ``fn(name, env_kwargs)``, returning the settings the env
            actually runs with (defaults filled in, no-op values dropped). The dataset cache key hashes those, so
            settings given in different but equivalent ways share one cached dataset.
        recall: how the task's annotator means its pairs, ``"observations"`` (``o_p`` is recalled) or ``"tokens"``
            (``o_p`` and ``a_p``: every previous token, as the thesis' Searing Spotlights annotator); see
            :mod:`memory.tokens`. It maps stored pairs onto tokens, so changing it needs no new dataset.
    """

    producer: str
    make_env: str
    name: str
    embedder: str
    settings: str | None = None
    recall: str = "observations"

    def __post_init__(self) -> None:
        if self.recall not in RECALL_MODES:
            raise ValueError(f"recall must be one of {', '.join(RECALL_MODES)}, got {self.recall!r}")


# The tasks ``memory.fit --task`` accepts. Memory Gym adds its own with :func:`register_task`.
TASKS: dict[str, TaskSpec] = {
    task: TaskSpec("envs.ltmb:expert_episode", "envs.ltmb:make_env", task, "minigrid")
    for task in ("hallway", "ordering", "counting")
}

# The thesis' dataset sizes (appendix, "Environment Settings").
THESIS_SIZES = {
    "hallway": 5000,
    "ordering": 5000,
    "counting": 10000,
    "mortar-mayhem": 4000,
    "mystery-path": 4000,
    "searing-spotlights": 40000,
}


class DatasetError(ValueError):
    """A dataset file that is malformed or inconsistent; the message names the trajectory (and the pair)."""


def register_task(task: str, spec: TaskSpec) -> None:
    """Register (or replace) a task: its expert producer, env builder and embedder."""
    refs = [spec.producer, spec.make_env] + ([spec.settings] if spec.settings is not None else [])
    for ref in refs:
        if ":" not in ref:
            raise ValueError(f"{ref!r} must look like 'module:function'")
    TASKS[task] = spec


# Memory Gym: 84x84 RGB frames through the Nature CNN. Registered here, beside LTMB, so that spawned
# generation and rollout workers know the tasks too; envs.memorygym is only imported when a task is used.
for _task in ("mortar-mayhem", "mystery-path", "searing-spotlights"):
    register_task(_task, TaskSpec("envs.memorygym:expert_episode", "envs.memorygym:make_env", _task, "nature",
                                  settings="envs.memorygym:resolve_settings",
                                  recall="tokens" if _task == "searing-spotlights" else "observations"))


def _resolve(producer: str) -> Callable[..., Any]:
    module, _, name = producer.partition(":")
    return getattr(importlib.import_module(module), name)


# --------------------------------------------------------------------------------------------------- validation


def _bad_pair_message(traj: int, p: int, q: int, length: int) -> str:
    if p > q:
        why = "p > q"
    elif p < 0:
        why = "p < 0"
    else:
        why = f"q >= trajectory length {length}"
    return f"trajectory {traj}, pair ({p}, {q}): {why}"


def check_pairs(pairs: np.ndarray | torch.Tensor | Sequence, length: int, *, trajectory: int) -> np.ndarray:
    """Validate the pairs of one trajectory.

    Args:
        pairs: ``[K, 2]`` rows ``(p, q)``.
        length: the trajectory's number of steps.
        trajectory: its index, used in the error message.

    Returns:
        The pairs as an int64 array of shape ``[K, 2]``.

    Raises:
        DatasetError: naming the trajectory and the first bad pair, e.g. ``trajectory 17, pair (40, 12): p > q``.
    """
    arr = np.asarray(pairs, dtype=np.int64) if len(pairs) else np.zeros((0, 2), np.int64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise DatasetError(f"trajectory {trajectory}: pairs must have shape [K, 2], got {list(arr.shape)}")
    bad = (arr[:, 0] < 0) | (arr[:, 0] > arr[:, 1]) | (arr[:, 1] >= length)
    if bad.any():
        p, q = (int(v) for v in arr[int(np.argmax(bad))])
        raise DatasetError(_bad_pair_message(trajectory, p, q, length))
    return arr


def _check_table(pairs: np.ndarray, lengths: np.ndarray) -> None:
    """Validate a flat ``[K, 3]`` (trajectory, p, q) table against trajectory lengths, naming the first bad row."""
    if pairs.ndim != 2 or pairs.shape[1] != 3:
        raise DatasetError(f"pairs table must have shape [K, 3], got {list(pairs.shape)}")
    if len(pairs) == 0:
        return
    traj, p, q = pairs[:, 0], pairs[:, 1], pairs[:, 2]
    out = (traj < 0) | (traj >= len(lengths))
    if out.any():
        row = int(np.argmax(out))
        raise DatasetError(
            f"pair row {row}: trajectory {int(traj[row])} out of range (dataset has {len(lengths)} trajectories)"
        )
    bad = (p < 0) | (p > q) | (q >= lengths[traj])
    if bad.any():
        row = int(np.argmax(bad))
        t = int(traj[row])
        raise DatasetError(_bad_pair_message(t, int(p[row]), int(q[row]), int(lengths[t])))
    if (np.diff(traj) < 0).any():
        raise DatasetError("pairs table is not sorted by trajectory")


def _sha256(path: Path, chunk: int = 1 << 22) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _write_json_atomic(path: Path, data: Any) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(data, f, indent=2, sort_keys=True)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


# ------------------------------------------------------------------------------------------------------ writing


class _ArrayFile:
    """An append-only raw array file that hashes what it writes."""

    def __init__(self, path: Path, dtype: np.dtype, row_shape: tuple[int, ...]) -> None:
        self.path, self.dtype, self.row_shape = path, np.dtype(dtype), tuple(row_shape)
        self.rows = 0
        self.sha = hashlib.sha256()
        self.file = open(path, "wb")

    def append(self, rows: np.ndarray) -> None:
        rows = np.ascontiguousarray(rows, dtype=self.dtype)
        if rows.shape[1:] != self.row_shape:
            raise DatasetError(f"{self.path.name}: rows of shape {list(rows.shape[1:])}, expected {list(self.row_shape)}")
        data = rows.tobytes()
        self.file.write(data)
        self.sha.update(data)
        self.rows += len(rows)

    def close(self) -> dict[str, Any]:
        self.file.flush()
        os.fsync(self.file.fileno())
        self.file.close()
        return {
            "file": self.path.name,
            "dtype": self.dtype.name,
            "shape": [self.rows, *self.row_shape],
            "sha256": self.sha.hexdigest(),
        }


class DatasetWriter:
    """Stream trajectories into a new dataset folder; the folder appears, complete, only on :meth:`close`.

    Everything is written into a temporary sibling folder that is renamed into place at the end, so a crash never
    leaves a half-written dataset under ``root``.

    Args:
        root: the dataset folder to create (replaced if it exists).
        task: task name.
        obs_shape: shape of one observation, e.g. ``(7, 7, 3)`` or ``(84, 84, 3)``.
        obs_dtype: numpy dtype name of observations.
        num_actions: size of the discrete action set.
        env_kwargs: the environment settings the trajectories come from.
        meta: anything else to record in the manifest (producer, generation settings, versions).

    Examples:
        >>> with DatasetWriter(path, task="hallway", obs_shape=(7, 7, 3), num_actions=7) as w:  # doctest: +SKIP
        ...     w.add(observations, actions, pairs, seed=3)
    """

    def __init__(
        self,
        root: str | Path,
        *,
        task: str,
        obs_shape: Sequence[int],
        obs_dtype: str = "uint8",
        num_actions: int,
        env_kwargs: Mapping[str, Any] | None = None,
        meta: Mapping[str, Any] | None = None,
    ) -> None:
        self.root = Path(root)
        self.root.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = Path(tempfile.mkdtemp(dir=self.root.parent, prefix=f".{self.root.name}.", suffix=".tmp"))
        self.task, self.obs_shape, self.num_actions = task, tuple(int(s) for s in obs_shape), int(num_actions)
        self.obs_dtype = np.dtype(obs_dtype)
        self.env_kwargs, self.meta = dict(env_kwargs or {}), dict(meta or {})
        self.files = {
            "observations": _ArrayFile(self.tmp / "observations.bin", self.obs_dtype, self.obs_shape),
            "actions": _ArrayFile(self.tmp / "actions.bin", np.int64, ()),
            "pairs": _ArrayFile(self.tmp / "pairs.bin", np.int64, (3,)),
        }
        self.offsets: list[int] = []
        self.lengths: list[int] = []
        self.seeds: list[int] = []
        self.success: list[bool] = []
        self.annotated: list[bool] = []
        self.steps = 0

    def add(
        self,
        observations: np.ndarray,
        actions: np.ndarray,
        pairs: np.ndarray | None,
        *,
        seed: int = -1,
        success: bool = True,
    ) -> int:
        """Append one trajectory; ``pairs=None`` stores it unannotated. Returns its index."""
        i = len(self.lengths)
        observations = np.asarray(observations)
        actions = np.asarray(actions, dtype=np.int64).reshape(-1)
        length = len(actions)
        if length < 1:
            raise DatasetError(f"trajectory {i}: no steps")
        if tuple(observations.shape) != (length, *self.obs_shape):
            raise DatasetError(
                f"trajectory {i}: observations of shape {list(observations.shape)}, "
                f"expected {[length, *self.obs_shape]}"
            )
        if observations.dtype != self.obs_dtype:
            raise DatasetError(f"trajectory {i}: observations of dtype {observations.dtype}, expected {self.obs_dtype}")
        if ((actions < 0) | (actions >= self.num_actions)).any():
            t = int(np.argmax((actions < 0) | (actions >= self.num_actions)))
            raise DatasetError(f"trajectory {i}, step {t}: action {int(actions[t])} not in [0, {self.num_actions})")
        self.files["observations"].append(observations)
        self.files["actions"].append(actions)
        if pairs is not None:
            arr = _sorted_unique(check_pairs(pairs, length, trajectory=i))
            self.files["pairs"].append(np.concatenate([np.full((len(arr), 1), i, np.int64), arr], axis=1))
        self.offsets.append(self.steps)
        self.lengths.append(length)
        self.seeds.append(int(seed))
        self.success.append(bool(success))
        self.annotated.append(pairs is not None)
        self.steps += length
        return i

    def _small(self, name: str, values: list, dtype: Any) -> dict[str, Any]:
        f = _ArrayFile(self.tmp / f"{name}.bin", dtype, ())
        f.append(np.asarray(values, dtype=dtype).reshape(-1))
        return f.close()

    def close(self) -> Path:
        """Finish the files, write the manifest and move the folder into place. Returns the dataset folder."""
        if not self.lengths:
            raise DatasetError("a dataset needs at least one trajectory")
        arrays = {name: f.close() for name, f in self.files.items()}
        arrays["offsets"] = self._small("offsets", self.offsets, np.int64)
        arrays["lengths"] = self._small("lengths", self.lengths, np.int64)
        arrays["seeds"] = self._small("seeds", self.seeds, np.int64)
        arrays["success"] = self._small("success", self.success, np.bool_)
        arrays["annotated"] = self._small("annotated", self.annotated, np.bool_)
        manifest = {
            "format": FORMAT,
            "version": VERSION,
            "task": self.task,
            "env_kwargs": self.env_kwargs,
            "obs_shape": list(self.obs_shape),
            "obs_dtype": self.obs_dtype.name,
            "num_actions": self.num_actions,
            "num_trajectories": len(self.lengths),
            "num_steps": self.steps,
            "num_pairs": arrays["pairs"]["shape"][0],
            "arrays": arrays,
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            **self.meta,
        }
        manifest["checksum"] = _manifest_checksum(manifest)
        _write_json_atomic(self.tmp / MANIFEST, manifest)
        _fsync_dir(self.tmp)
        _replace_dir(self.tmp, self.root)
        return self.root

    def abort(self) -> None:
        """Drop the temporary folder."""
        for f in self.files.values():
            if not f.file.closed:
                f.file.close()
        shutil.rmtree(self.tmp, ignore_errors=True)

    def __enter__(self) -> "DatasetWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def _manifest_checksum(manifest: Mapping[str, Any]) -> str:
    """One checksum over the array checksums and the settings: any change of data or settings changes it."""
    body = {k: v for k, v in manifest.items() if k not in ("checksum", "created")}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def _replace_dir(src: Path, dst: Path) -> None:
    """Move folder ``src`` to ``dst``, replacing an existing ``dst`` (old one moved aside first, then deleted)."""
    old = None
    if dst.exists():
        old = dst.with_name(f".{dst.name}.old-{os.getpid()}-{time.monotonic_ns()}")
        os.rename(dst, old)
    os.rename(src, dst)
    _fsync_dir(dst.parent)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _sorted_unique(pairs: np.ndarray) -> np.ndarray:
    if len(pairs) == 0:
        return pairs.reshape(0, 2)
    return np.unique(pairs, axis=0)


# ------------------------------------------------------------------------------------------------------ reading


@dataclasses.dataclass
class DemoDataset:
    """Demonstrations with memory dependency pairs, memory-mapped from a dataset folder (see :func:`load_dataset`).

    Attributes:
        manifest: the parsed ``manifest.json``.
        observations: ``[N, *obs_shape]`` all steps, memory-mapped.
        actions: ``[N]`` int64.
        offsets, lengths, seeds: ``[M]`` int64 per trajectory.
        success, annotated: ``[M]`` bool per trajectory.
        pairs: ``[K, 3]`` int64 rows (trajectory, p, q) sorted by trajectory (annotation side file merged).
        root: the folder it was loaded from, or ``None`` for a transformed copy.
    """

    manifest: dict[str, Any]
    observations: torch.Tensor
    actions: torch.Tensor
    offsets: torch.Tensor
    lengths: torch.Tensor
    seeds: torch.Tensor
    success: torch.Tensor
    annotated: torch.Tensor
    pairs: torch.Tensor
    root: Path | None = None

    def __post_init__(self) -> None:
        traj = self.pairs[:, 0]
        m = len(self.lengths)
        self._pair_start = torch.searchsorted(traj.contiguous(), torch.arange(m + 1))

    def __len__(self) -> int:
        return len(self.lengths)

    @property
    def task(self) -> str:
        return self.manifest["task"]

    @property
    def env_kwargs(self) -> dict[str, Any]:
        return dict(self.manifest.get("env_kwargs", {}))

    @property
    def recall(self) -> str:
        """How the task's pairs map onto tokens (:attr:`TaskSpec.recall`; an unregistered task's: observations)."""
        spec = TASKS.get(self.task)
        return spec.recall if spec is not None else "observations"

    @property
    def obs_shape(self) -> tuple[int, ...]:
        return tuple(self.manifest["obs_shape"])

    @property
    def num_actions(self) -> int:
        return int(self.manifest["num_actions"])

    @property
    def max_length(self) -> int:
        return int(self.lengths.max())

    def pairs_of(self, i: int) -> torch.Tensor:
        """The ``[k, 2]`` pairs (p, q) of trajectory ``i``."""
        return self.pairs[self._pair_start[i] : self._pair_start[i + 1], 1:]

    def episode(self, i: int) -> TensorDict:
        """Trajectory ``i`` as a TensorDict of batch size ``[T]`` (keys observation, action)."""
        start, length = int(self.offsets[i]), int(self.lengths[i])
        return TensorDict(
            {OBSERVATION: self.observations[start : start + length].clone(), ACTION: self.actions[start : start + length].clone()},
            batch_size=[length],
        )

    def collate(self, indices: Sequence[int] | torch.Tensor) -> TensorDict:
        """A padded batch of the given trajectories, padded to the longest of them (not of the dataset).

        Returns:
            TensorDict of batch size ``[B]`` with observation ``[B, T, *obs]``, action ``[B, T]`` (padding 0),
            length ``[B]``, annotated ``[B]``, pairs ``[B, K_max, 2]`` (padding -1), pair_count ``[B]``, index ``[B]``,
            recall_tokens ``[B]`` (the task's :attr:`TaskSpec.recall` is ``"tokens"``).
        """
        idx = torch.as_tensor(list(indices) if not torch.is_tensor(indices) else indices, dtype=torch.long)
        lengths = self.lengths[idx]
        longest = int(lengths.max())
        b = len(idx)
        obs = torch.zeros((b, longest, *self.obs_shape), dtype=self.observations.dtype)
        act = torch.zeros((b, longest), dtype=torch.long)
        starts = self.offsets[idx]
        # One gather for all real steps: flat step ids of every (row, t < length).
        t = torch.arange(longest)
        valid = t[None, :] < lengths[:, None]
        steps = (starts[:, None] + t[None, :])[valid]
        obs[valid] = self.observations[steps]
        act[valid] = self.actions[steps]
        counts = (self._pair_start[idx + 1] - self._pair_start[idx]).long()
        kmax = max(int(counts.max()) if b else 0, 1)
        pairs = torch.full((b, kmax, 2), -1, dtype=torch.long)
        for row, i in enumerate(idx.tolist()):
            k = int(counts[row])
            if k:
                pairs[row, :k] = self.pairs[self._pair_start[i] : self._pair_start[i + 1], 1:]
        return TensorDict(
            {
                OBSERVATION: obs,
                ACTION: act,
                LENGTH: lengths.clone(),
                ANNOTATED: self.annotated[idx].clone(),
                PAIRS: pairs,
                PAIR_COUNT: counts,
                INDEX: idx,
                RECALL_TOKENS: torch.full((b,), self.recall == "tokens", dtype=torch.bool),
            },
            batch_size=[b],
        )

    def with_pairs(self, pairs: torch.Tensor, annotated: torch.Tensor, **manifest_updates: Any) -> "DemoDataset":
        """A copy sharing the steps, with another pairs table and annotated flags (validated)."""
        pairs = torch.as_tensor(pairs, dtype=torch.long).reshape(-1, 3)
        if len(pairs):
            order = torch.from_numpy(np.lexsort((pairs[:, 1].numpy(), pairs[:, 2].numpy(), pairs[:, 0].numpy())))
            pairs = pairs[order]
        _check_table(pairs.numpy(), self.lengths.numpy())
        manifest = {**self.manifest, **manifest_updates, "num_pairs": len(pairs)}
        return dataclasses.replace(
            self, manifest=manifest, pairs=pairs, annotated=torch.as_tensor(annotated, dtype=torch.bool).clone(), root=None
        )

    def split(self, val_fraction: float, *, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
        """A seeded split of trajectory indices into (train, held-out)."""
        m = len(self)
        n_val = int(round(val_fraction * m))
        if val_fraction > 0:
            n_val = min(max(n_val, 1), m - 1)
        perm = torch.randperm(m, generator=torch.Generator().manual_seed(int(seed)))
        return perm[n_val:].sort().values, perm[:n_val].sort().values

    def sample_index(self) -> int:
        """A trajectory to plot: the first annotated one with pairs, else 0."""
        counts = self._pair_start[1:] - self._pair_start[:-1]
        ok = torch.nonzero(self.annotated & (counts > 0)).flatten()
        return int(ok[0]) if len(ok) else 0


def _map(root: Path, spec: Mapping[str, Any], verify: bool) -> torch.Tensor:
    path = root / spec["file"]
    if not path.is_file():
        raise DatasetError(f"{root}: missing array file {spec['file']}")
    dtype = np.dtype(spec["dtype"])
    shape = [int(s) for s in spec["shape"]]
    expected = int(np.prod(shape)) * dtype.itemsize
    size = path.stat().st_size
    if size != expected:
        raise DatasetError(f"{root}: {spec['file']} holds {size} bytes, expected {expected} for shape {shape} {dtype}")
    if verify and _sha256(path) != spec["sha256"]:
        raise DatasetError(f"{root}: {spec['file']} does not match its checksum (corrupt or edited)")
    tdtype = torch.from_numpy(np.zeros(0, dtype)).dtype
    if expected == 0:
        return torch.zeros(shape, dtype=tdtype)
    return MemoryMappedTensor.from_filename(path, dtype=tdtype, shape=shape, mode="r")


def read_annotations(root: str | Path) -> dict[str, Any]:
    """The annotation side file of a dataset (``{"trajectories": {}}`` when there is none)."""
    path = Path(root) / ANNOTATIONS
    if not path.is_file():
        return {"format": ANNOTATIONS_FORMAT, "version": VERSION, "trajectories": {}}
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise DatasetError(f"{path}: not valid JSON ({err})") from None
    if not isinstance(data, dict) or not isinstance(data.get("trajectories"), dict):
        raise DatasetError(f"{path}: expected an object with a 'trajectories' mapping")
    return data


def _merge_annotations(root: Path, pairs: np.ndarray, annotated: np.ndarray, lengths: np.ndarray):
    edits = read_annotations(root)["trajectories"]
    if not edits:
        return pairs, annotated
    annotated = annotated.copy()
    replaced = np.zeros(len(lengths), bool)
    extra = []
    for key, entry in edits.items():
        try:
            i = int(key)
        except ValueError:
            raise DatasetError(f"{root / ANNOTATIONS}: trajectory key {key!r} is not an integer") from None
        if not 0 <= i < len(lengths):
            raise DatasetError(f"{root / ANNOTATIONS}: trajectory {i} out of range (dataset has {len(lengths)})")
        replaced[i] = True
        new = entry.get("pairs") if isinstance(entry, dict) else None
        annotated[i] = new is not None
        if new:
            arr = _sorted_unique(check_pairs(new, int(lengths[i]), trajectory=i))
            extra.append(np.concatenate([np.full((len(arr), 1), i, np.int64), arr], axis=1))
    kept = pairs[~replaced[pairs[:, 0]]] if len(pairs) else pairs
    table = np.concatenate([kept, *extra], axis=0) if extra else kept
    order = np.lexsort((table[:, 1], table[:, 2], table[:, 0]))
    return table[order], annotated


def load_dataset(root: str | Path, *, verify: bool = True) -> DemoDataset:
    """Open and validate a dataset folder.

    Args:
        root: the dataset folder.
        verify: also recompute the sha256 of every array file (reads everything once); sizes, shapes, indices and
            pairs are always checked.

    Returns:
        The dataset, memory-mapped, with the annotation side file merged.

    Raises:
        DatasetError: naming what is wrong; a bad pair names its trajectory and the pair, e.g.
            ``trajectory 17, pair (40, 12): p > q``.
    """
    root = Path(root)
    path = root / MANIFEST
    if not path.is_file():
        raise DatasetError(f"{root}: no {MANIFEST} (not a dataset folder, or an unfinished one)")
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise DatasetError(f"{path}: not valid JSON ({err})") from None
    if manifest.get("format") != FORMAT:
        raise DatasetError(f"{path}: format {manifest.get('format')!r}, expected {FORMAT!r}")
    if manifest.get("version") != VERSION:
        raise DatasetError(f"{path}: version {manifest.get('version')!r}, this code reads version {VERSION}")
    for key in ("task", "obs_shape", "obs_dtype", "num_actions", "arrays", "num_trajectories", "num_steps"):
        if key not in manifest:
            raise DatasetError(f"{path}: missing key {key!r}")
    if verify and manifest.get("checksum") != _manifest_checksum(manifest):
        raise DatasetError(f"{path}: manifest checksum mismatch (edited by hand?)")
    arrays = manifest["arrays"]
    names = ("observations", "actions", "offsets", "lengths", "seeds", "success", "annotated", "pairs")
    for name in names:
        if name not in arrays:
            raise DatasetError(f"{path}: no array {name!r} listed")
    t = {name: _map(root, arrays[name], verify) for name in names}
    m, n = int(manifest["num_trajectories"]), int(manifest["num_steps"])
    obs_shape = [int(s) for s in manifest["obs_shape"]]
    if list(t["observations"].shape) != [n, *obs_shape]:
        raise DatasetError(f"{root}: observations of shape {list(t['observations'].shape)}, manifest says {[n, *obs_shape]}")
    if str(t["observations"].dtype).removeprefix("torch.") != np.dtype(manifest["obs_dtype"]).name:
        raise DatasetError(f"{root}: observations of dtype {t['observations'].dtype}, manifest says {manifest['obs_dtype']}")
    for name in ("offsets", "lengths", "seeds", "success", "annotated"):
        if list(t[name].shape) != [m]:
            raise DatasetError(f"{root}: {name} of shape {list(t[name].shape)}, expected [{m}]")
    if list(t["actions"].shape) != [n]:
        raise DatasetError(f"{root}: actions of shape {list(t['actions'].shape)}, expected [{n}]")
    lengths, offsets = t["lengths"].numpy(), t["offsets"].numpy()
    if (lengths < 1).any():
        i = int(np.argmax(lengths < 1))
        raise DatasetError(f"trajectory {i}: length {int(lengths[i])} < 1")
    expected_offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    if (offsets != expected_offsets).any():
        i = int(np.argmax(offsets != expected_offsets))
        raise DatasetError(f"trajectory {i}: offset {int(offsets[i])}, expected {int(expected_offsets[i])}")
    if int(lengths.sum()) != n:
        raise DatasetError(f"{root}: trajectory lengths sum to {int(lengths.sum())}, but there are {n} steps")
    actions = t["actions"].numpy()
    a = int(manifest["num_actions"])
    bad = (actions < 0) | (actions >= a)
    if bad.any():
        step = int(np.argmax(bad))
        i = int(np.searchsorted(offsets, step, side="right") - 1)
        raise DatasetError(f"trajectory {i}, step {step - int(offsets[i])}: action {int(actions[step])} not in [0, {a})")
    pairs = t["pairs"].numpy()
    _check_table(pairs, lengths)
    pairs, annotated = _merge_annotations(root, np.asarray(pairs), t["annotated"].numpy(), lengths)
    # Only the observations stay memory-mapped; the rest is small and read once.
    return DemoDataset(
        manifest=manifest,
        observations=t["observations"],
        actions=t["actions"].as_subclass(torch.Tensor).clone(),
        offsets=t["offsets"].as_subclass(torch.Tensor).clone(),
        lengths=t["lengths"].as_subclass(torch.Tensor).clone(),
        seeds=t["seeds"].as_subclass(torch.Tensor).clone(),
        success=t["success"].as_subclass(torch.Tensor).clone(),
        annotated=torch.from_numpy(np.ascontiguousarray(annotated)),
        pairs=torch.from_numpy(np.ascontiguousarray(pairs, dtype=np.int64)),
        root=root,
    )


# -------------------------------------------------------------------------------------------- editing the pairs


@contextlib.contextmanager
def file_lock(path: Path) -> Iterator[None]:
    """Hold an exclusive ``flock`` on ``path`` (created if missing) for the ``with`` block; other holders wait."""
    with open(path, "a+") as lock:
        fcntl.flock(lock.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock.fileno(), fcntl.LOCK_UN)


def set_trajectory_pairs(
    root: str | Path,
    trajectory: int,
    pairs: Sequence[Sequence[int]] | np.ndarray | None,
    **info: Any,
) -> None:
    """Replace the pairs of one trajectory, atomically, through the annotation side file.

    Safe against concurrent writers (an exclusive lock around read-modify-write) and crashes (temporary file, fsync,
    rename). The pairs are validated first; a bad one raises :class:`DatasetError` and nothing is written.

    Args:
        root: the dataset folder.
        trajectory: the trajectory index.
        pairs: ``[[p, q], ...]``; ``None`` marks the trajectory unannotated (no memory loss on it).
        **info: JSON-safe extras kept with the entry, e.g. ``seconds=12.5`` spent annotating it.
    """
    root = Path(root)
    manifest = json.loads((root / MANIFEST).read_text())
    lengths = _map(root, manifest["arrays"]["lengths"], verify=False)
    if not 0 <= int(trajectory) < len(lengths):
        raise DatasetError(f"trajectory {trajectory} out of range (dataset has {len(lengths)} trajectories)")
    entry: dict[str, Any] = {"pairs": None, "updated": time.time(), **info}
    if pairs is not None:
        arr = _sorted_unique(check_pairs(pairs, int(lengths[int(trajectory)]), trajectory=int(trajectory)))
        entry["pairs"] = arr.tolist()
    with file_lock(root / ANNOTATIONS_LOCK):
        data = read_annotations(root)
        data["trajectories"][str(int(trajectory))] = entry
        _write_json_atomic(root / ANNOTATIONS, data)


def compact_annotations(root: str | Path) -> None:
    """Fold ``annotations.json`` into the pairs and annotated arrays and remove the side file.

    The new arrays are written under new file names; the atomic rewrite of ``manifest.json`` that points at them is
    the commit point. A crash before it leaves the old manifest, old files and the side file; a crash after it leaves
    the new files plus a side file whose merge is a no-op.
    """
    root = Path(root)
    with file_lock(root / ANNOTATIONS_LOCK):
        ds = load_dataset(root, verify=True)
        manifest = dict(ds.manifest)
        arrays = dict(manifest["arrays"])
        old_files = []
        for name, values, dtype in (("pairs", ds.pairs.numpy(), np.int64), ("annotated", ds.annotated.numpy(), np.bool_)):
            fd, tmp = tempfile.mkstemp(dir=root, prefix=f".{name}.", suffix=".tmp")
            os.close(fd)
            f = _ArrayFile(Path(tmp), dtype, tuple(values.shape[1:]))
            f.append(values)
            spec = f.close()
            final = f"{name}-{spec['sha256'][:12]}.bin"
            os.replace(tmp, root / final)
            if arrays[name]["file"] != final:
                old_files.append(arrays[name]["file"])
            arrays[name] = {**spec, "file": final}
        manifest["arrays"] = arrays
        manifest["num_pairs"] = len(ds.pairs)
        manifest["checksum"] = _manifest_checksum(manifest)
        del ds
        _write_json_atomic(root / MANIFEST, manifest)
        _fsync_dir(root)
        for name in [ANNOTATIONS, *old_files]:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(root / name)


def _extend_array(root: Path, name: str, spec: Mapping[str, Any], rows: np.ndarray) -> dict[str, Any]:
    """Write ``old file + rows`` as a new, fully hashed array file ``<name>-<sha12>.bin``; returns its spec."""
    dtype, shape = np.dtype(spec["dtype"]), [int(s) for s in spec["shape"]]
    fd, tmp = tempfile.mkstemp(dir=root, prefix=f".{name}.", suffix=".tmp")
    os.close(fd)
    try:
        f = _ArrayFile(Path(tmp), dtype, tuple(shape[1:]))
        with open(root / spec["file"], "rb") as old:
            while block := old.read(1 << 22):
                f.file.write(block)
                f.sha.update(block)
        f.rows = shape[0]
        f.append(rows)
        new = f.close()
        final = f"{name}-{new['sha256'][:12]}.bin"
        os.replace(tmp, root / final)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return {**new, "file": final}


def append_trajectory(
    root: str | Path,
    observations: np.ndarray,
    actions: np.ndarray,
    pairs: np.ndarray | Sequence | None = None,
    *,
    seed: int = -1,
    success: bool = True,
) -> int:
    """Append one trajectory to an existing dataset folder (a demonstration a person just recorded).

    The trajectory is validated as :meth:`DatasetWriter.add` validates it. Every array file is rewritten under a new
    name (the old content, then the new rows, hashed as written) and the atomic rewrite of ``manifest.json`` that
    points at the new files is the commit point, as in :func:`compact_annotations`: a crash before it leaves the old
    dataset, one after it the new. Annotation side-file entries keep their meaning (existing indices do not move).
    It costs one copy of the dataset, so it suits datasets collected by hand; bulk data goes through
    :class:`DatasetWriter`.

    Args:
        root: the dataset folder.
        observations: ``[T, *obs_shape]`` of the dataset's dtype.
        actions: ``[T]`` in ``[0, num_actions)``.
        pairs: ``[K, 2]`` memory dependency pairs, or ``None`` to store it unannotated.
        seed: the env seed it came from (-1: unknown).
        success: whether the episode succeeded.

    Returns:
        The new trajectory's index.

    Raises:
        DatasetError: naming the trajectory (and step or pair) for a trajectory that does not fit the dataset.
    """
    root = Path(root)
    with file_lock(root / ANNOTATIONS_LOCK):
        ds = load_dataset(root, verify=False)
        manifest = dict(ds.manifest)
        i, obs_shape, obs_dtype = len(ds), tuple(ds.obs_shape), np.dtype(manifest["obs_dtype"])
        del ds
        observations = np.asarray(observations)
        actions = np.asarray(actions, dtype=np.int64).reshape(-1)
        length = len(actions)
        if length < 1:
            raise DatasetError(f"trajectory {i}: no steps")
        if tuple(observations.shape) != (length, *obs_shape):
            raise DatasetError(
                f"trajectory {i}: observations of shape {list(observations.shape)}, expected {[length, *obs_shape]}"
            )
        if observations.dtype != obs_dtype:
            raise DatasetError(f"trajectory {i}: observations of dtype {observations.dtype}, expected {obs_dtype}")
        a = int(manifest["num_actions"])
        if ((actions < 0) | (actions >= a)).any():
            t = int(np.argmax((actions < 0) | (actions >= a)))
            raise DatasetError(f"trajectory {i}, step {t}: action {int(actions[t])} not in [0, {a})")
        table = np.zeros((0, 3), np.int64)
        if pairs is not None:
            arr = _sorted_unique(check_pairs(pairs, length, trajectory=i))
            table = np.concatenate([np.full((len(arr), 1), i, np.int64), arr], axis=1)
        rows = {
            "observations": observations,
            "actions": actions,
            "offsets": np.array([int(manifest["num_steps"])], np.int64),
            "lengths": np.array([length], np.int64),
            "seeds": np.array([int(seed)], np.int64),
            "success": np.array([bool(success)], np.bool_),
            "annotated": np.array([pairs is not None], np.bool_),
            "pairs": table,
        }
        arrays = dict(manifest["arrays"])
        old_files = []
        for name, new_rows in rows.items():
            spec = _extend_array(root, name, arrays[name], new_rows)
            if spec["file"] != arrays[name]["file"]:
                old_files.append(arrays[name]["file"])
            arrays[name] = spec
        manifest.update(
            arrays=arrays,
            num_trajectories=i + 1,
            num_steps=int(manifest["num_steps"]) + length,
            num_pairs=int(arrays["pairs"]["shape"][0]),
        )
        manifest["checksum"] = _manifest_checksum(manifest)
        _write_json_atomic(root / MANIFEST, manifest)
        _fsync_dir(root)
        for name in old_files:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(root / name)
    return i


# ------------------------------------------------------------------------------------------ ablation transforms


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


# ------------------------------------------------------------------------------------------------- generation


def _versions(producer: str) -> dict[str, str]:
    """Package versions and a hash of the producer's package sources, so a changed expert invalidates the cache."""
    out = {"format": str(VERSION)}
    for pkg in ("longhorizon", "gymnasium", "minigrid", "numpy", "memory-gym"):
        with contextlib.suppress(importlib.metadata.PackageNotFoundError):
            out[pkg] = importlib.metadata.version(pkg)
    module = producer.partition(":")[0]
    with contextlib.suppress(ImportError, AttributeError, TypeError):
        spec = importlib.util.find_spec(module)
        if spec is not None and spec.origin:
            folder = Path(spec.origin).parent
            h = hashlib.sha256()
            for src in sorted(folder.rglob("*.py")):
                h.update(src.relative_to(folder).as_posix().encode())
                h.update(src.read_bytes())
            out["producer_source"] = h.hexdigest()[:16]
    return out


def cache_key(task: str, *, n: int, seed: int, env_kwargs: Mapping[str, Any] | None = None) -> tuple[str, dict]:
    """The cache key of a generated dataset and what it was computed from."""
    if task not in TASKS:
        raise KeyError(f"no task {task!r} registered; registered: {', '.join(TASKS)}")
    spec = TASKS[task]
    producer, producer_task = spec.producer, spec.name
    env_kwargs = dict(env_kwargs or {})
    if spec.settings is not None:
        env_kwargs = dict(_resolve(spec.settings)(producer_task, env_kwargs))
    what = {
        "task": task,
        "producer": producer,
        "producer_task": producer_task,
        "make_env": spec.make_env,
        "n": int(n),
        "seed": int(seed),
        "env_kwargs": dict(sorted(env_kwargs.items())),
        "versions": _versions(producer),
    }
    return hashlib.sha256(json.dumps(what, sort_keys=True, default=str).encode()).hexdigest()[:16], what


def default_cache_dir() -> Path:
    """``$LONGHORIZON_CACHE/memory`` if set, else ``~/.cache/longhorizon/memory``."""
    return cache_root() / "memory"


def _init_worker() -> None:
    torch.set_num_threads(1)
    os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")


def _produce(job: tuple[str, str, int, dict]) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, bool]:
    producer, producer_task, seed, env_kwargs = job
    ep = _resolve(producer)(producer_task, seed=seed, env_kwargs=env_kwargs or None)
    # A producer may say it drew the episode from another env seed (Mystery Path, on the rare layouts its exploring
    # expert cannot finish in time); seeds.bin then records that one.
    used = getattr(ep, "seed", None)
    return (
        seed if used is None else int(used),
        np.asarray(ep.observations),
        np.asarray(ep.actions, dtype=np.int64),
        np.asarray(ep.pairs, dtype=np.int64).reshape(-1, 2),
        bool(ep.success),
    )


def generate_dataset(
    task: str,
    *,
    n: int,
    seed: int,
    env_kwargs: Mapping[str, Any] | None = None,
    workers: int | None = None,
    cache_dir: str | Path | None = None,
    progress: bool = True,
    num_actions: int | None = None,
) -> DemoDataset:
    """Generate (or load from the cache) ``n`` annotated expert demonstrations of ``task``.

    Trajectory ``i`` comes from env seed ``seed * SEED_STRIDE + i``. Episodes are produced in ``workers`` spawned
    processes (default: every core), streamed into a :class:`DatasetWriter` in order, and the result is cached under
    ``cache_dir/<task>-n<n>-s<seed>-<key>`` where the key hashes the task, producer, n, seed, env settings (as the
    task's ``settings`` function resolves them, when it has one) and the
    package versions (plus the producer's source). A cached folder that fails validation, or whose key differs, is
    rebuilt.

    Args:
        task: a registered task (:data:`TASKS`).
        n: number of trajectories.
        seed: dataset seed (not the training seed).
        env_kwargs: environment settings, e.g. ``{"length": 5}``.
        workers: worker processes; ``0`` produces in this process.
        cache_dir: where datasets are cached; default :func:`default_cache_dir`.
        progress: show a tqdm bar.
        num_actions: size of the action set; default read from the task's env.

    Returns:
        The validated dataset.

    Raises:
        DatasetError: an expert episode failed or broke the format; the message names the seed.
    """
    if n < 1 or n >= SEED_STRIDE:
        raise ValueError(f"n must be in [1, {SEED_STRIDE}), got {n}")
    env_kwargs = dict(env_kwargs or {})
    key, what = cache_key(task, n=n, seed=seed, env_kwargs=env_kwargs)
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    root = cache / f"{task}-n{n}-s{seed}-{key}"
    cache.mkdir(parents=True, exist_ok=True)
    # One generation per dataset: a second run asking for the same one (e.g. seeds started side by side) waits here,
    # then loads the first one's folder instead of generating it again.
    with file_lock(cache / f".{root.name}.lock"):
        return _load_or_generate(task, root, key, what, n=n, seed=seed, env_kwargs=env_kwargs, workers=workers,
                                 progress=progress, num_actions=num_actions)


def _load_or_generate(task: str, root: Path, key: str, what: dict, *, n: int, seed: int, env_kwargs: dict,
                      workers: int | None, progress: bool, num_actions: int | None) -> DemoDataset:
    """The cached dataset at ``root`` if it is valid and its key is ``key``, else a newly generated one."""
    if root.exists():
        try:
            ds = load_dataset(root, verify=True)
            if ds.manifest.get("cache_key") == key:
                return ds
            reason = "its cache key differs"
        except DatasetError as err:
            reason = str(err)
        warnings.warn(f"rebuilding cached dataset {root}: {reason}", stacklevel=3)
    producer, producer_task = what["producer"], what["producer_task"]
    jobs = [(producer, producer_task, seed * SEED_STRIDE + i, env_kwargs) for i in range(n)]
    workers = os.cpu_count() or 1 if workers is None else workers
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n, desc=f"expert demonstrations ({task})", unit="traj", file=sys.stderr, dynamic_ncols=True)
    writer: DatasetWriter | None = None
    pool = None
    try:
        if workers > 0:
            pool = multiprocessing.get_context("spawn").Pool(workers, initializer=_init_worker)
            results: Iterable = pool.imap(_produce, jobs, chunksize=max(1, min(64, n // (8 * workers) or 1)))
        else:
            results = map(_produce, jobs)
        for s, obs, act, pairs, success in results:
            if not success:
                raise DatasetError(f"the {task} expert failed on seed {s}; every expert episode must succeed")
            if writer is None:
                writer = DatasetWriter(
                    root,
                    task=task,
                    obs_shape=obs.shape[1:],
                    obs_dtype=obs.dtype.name,
                    num_actions=num_actions or _num_actions(task, env_kwargs),
                    env_kwargs=env_kwargs,
                    meta={"producer": producer, "producer_task": producer_task, "cache_key": key,
                          "generation": {"n": n, "seed": seed, "seed_rule": f"seed * {SEED_STRIDE} + i"},
                          "versions": what["versions"]},
                )
            try:
                writer.add(obs, act, pairs, seed=s, success=success)
            except DatasetError as err:
                raise DatasetError(f"seed {s}: {err}") from None
            if bar is not None:
                bar.update(1)
        assert writer is not None
        writer.close()
        writer = None
    finally:
        if writer is not None:
            writer.abort()
        if pool is not None:
            pool.terminate()
            pool.join()
        if bar is not None:
            bar.close()
    return load_dataset(root, verify=False)


def make_task_env(task: str, **env_kwargs: Any):
    """Build the environment of a registered task (``TASKS[task].make_env``)."""
    spec = TASKS[task]
    return _resolve(spec.make_env)(spec.name, **env_kwargs)


def _num_actions(task: str, env_kwargs: Mapping[str, Any]) -> int:
    env = make_task_env(task, **env_kwargs)
    try:
        return int(env.action_space.n)
    finally:
        env.close()


__all__ = [
    "ACTION",
    "ANNOTATED",
    "DatasetError",
    "DatasetWriter",
    "DemoDataset",
    "EVAL_SEED_BASE",
    "INDEX",
    "LENGTH",
    "OBSERVATION",
    "PAIRS",
    "PAIR_COUNT",
    "RECALL_TOKENS",
    "TASKS",
    "TaskSpec",
    "SEED_STRIDE",
    "THESIS_SIZES",
    "append_trajectory",
    "cache_key",
    "check_pairs",
    "compact_annotations",
    "default_cache_dir",
    "generate_dataset",
    "keep_annotated_fraction",
    "load_dataset",
    "perturb_pairs",
    "read_annotations",
    "make_task_env",
    "file_lock",
    "register_task",
    "set_trajectory_pairs",
]
