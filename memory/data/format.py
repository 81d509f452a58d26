"""The dataset format on disk: names, versions, validation of pairs, and the array files.

See :mod:`memory.data` for the layout of a dataset folder. Every array is a raw row-major ``.bin`` file listed in
``manifest.json`` with its dtype, shape and sha256; the manifest carries one checksum over all of it.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from configs.run import atomic_file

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


class DatasetError(ValueError):
    """A dataset file that is malformed or inconsistent; the message names the trajectory (and the pair)."""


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
    try:
        arr = np.asarray(pairs, dtype=np.int64) if len(pairs) else np.zeros((0, 2), np.int64)
    except OverflowError:
        raise DatasetError(f"trajectory {trajectory}: a pair holds a timestep beyond any trajectory's length "
                           f"({length} steps here)") from None
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise DatasetError(f"trajectory {trajectory}: pairs must have shape [K, 2], got {list(arr.shape)}")
    bad = (arr[:, 0] < 0) | (arr[:, 0] > arr[:, 1]) | (arr[:, 1] >= length)
    if bad.any():
        p, q = (int(v) for v in arr[int(np.argmax(bad))])
        raise DatasetError(_bad_pair_message(trajectory, p, q, length))
    return arr


def check_table(pairs: np.ndarray, lengths: np.ndarray) -> None:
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


def sha256_file(path: Path, chunk: int = 1 << 22) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


class ArrayFile:
    """An append-only raw array file that hashes what it writes (``path`` opened here, or ``file`` given open)."""

    def __init__(self, path: Path, dtype: np.dtype, row_shape: tuple[int, ...], *, file: Any = None) -> None:
        self.path, self.dtype, self.row_shape = Path(path), np.dtype(dtype), tuple(row_shape)
        self.rows = 0
        self.sha = hashlib.sha256()
        self.owned = file is None
        self.file = open(path, "wb") if file is None else file

    def append(self, rows: np.ndarray) -> None:
        rows = np.ascontiguousarray(rows, dtype=self.dtype)
        if rows.shape[1:] != self.row_shape:
            raise DatasetError(f"{self.path.name}: rows of shape {list(rows.shape[1:])}, "
                               f"expected {list(self.row_shape)}")
        self.append_bytes(rows.tobytes(), len(rows))

    def append_bytes(self, data: bytes, rows: int) -> None:
        """Append ``rows`` rows already in this file's layout (e.g. copied from another array file)."""
        self.file.write(data)
        self.sha.update(data)
        self.rows += rows

    def close(self) -> dict[str, Any]:
        """Finish the file (flushed and fsynced where it was opened here); returns its spec."""
        if self.owned:
            self.file.flush()
            os.fsync(self.file.fileno())
            self.file.close()
        return {
            "file": self.path.name,
            "dtype": self.dtype.name,
            "shape": [self.rows, *self.row_shape],
            "sha256": self.sha.hexdigest(),
        }


def write_array(root: Path, name: str, dtype: Any, row_shape: tuple[int, ...],
                fill: Callable[[ArrayFile], None]) -> dict[str, Any]:
    """Write a new content-addressed array file ``root/<name>-<sha12>.bin`` atomically; returns its spec.

    ``fill(f)`` appends the rows (:meth:`ArrayFile.append`, :meth:`ArrayFile.append_bytes`). The file appears under
    its final name whole or not at all (:func:`configs.run.atomic_file`).
    """
    root = Path(root)
    spec: dict[str, Any] = {}

    def final() -> Path:
        return root / f"{name}-{spec['sha256'][:12]}.bin"

    with atomic_file(root / f"{name}.bin", "wb", final_path=final) as fh:
        f = ArrayFile(root / f"{name}.bin", dtype, tuple(row_shape), file=fh)
        fill(f)
        spec.update(f.close())
    return {**spec, "file": final().name}


def manifest_checksum(manifest: Mapping[str, Any]) -> str:
    """One checksum over the array checksums and the settings: any change of data or settings changes it."""
    body = {k: v for k, v in manifest.items() if k not in ("checksum", "created")}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def sorted_unique(pairs: np.ndarray) -> np.ndarray:
    if len(pairs) == 0:
        return pairs.reshape(0, 2)
    return np.unique(pairs, axis=0)
