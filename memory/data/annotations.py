"""Editing a dataset in place: the pairs of one trajectory through the annotation side file, folding the side file
into the arrays, and appending a trajectory recorded by hand; all under the dataset's lock."""

from __future__ import annotations

import contextlib
import json
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from filelock import FileLock

from configs.run import fsync_dir, write_json_atomic
from memory.data.format import (
    ANNOTATIONS,
    ANNOTATIONS_LOCK,
    MANIFEST,
    DatasetError,
    check_pairs,
    manifest_checksum,
    sorted_unique,
    write_array,
)
from memory.data.reader import load_dataset, map_array, read_annotations


def file_lock(path: Path) -> FileLock:
    """An exclusive lock on ``path`` (created if missing) for a ``with`` block; other holders wait.

    ``filelock``'s native lock: ``flock`` on POSIX, so it also excludes a process holding ``path`` with
    ``fcntl.flock``. The lock file is kept after release, so every holder locks the same file.

    Examples:
        >>> with file_lock(root / ANNOTATIONS_LOCK):  # doctest: +SKIP
        ...     data = read_annotations(root)
    """
    return FileLock(path, preserve_lock_file=True)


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
    lengths = map_array(root, manifest["arrays"]["lengths"], verify=False)
    if not 0 <= int(trajectory) < len(lengths):
        raise DatasetError(f"trajectory {trajectory} out of range (dataset has {len(lengths)} trajectories)")
    entry: dict[str, Any] = {"pairs": None, "updated": time.time(), **info}
    if pairs is not None:
        arr = sorted_unique(check_pairs(pairs, int(lengths[int(trajectory)]), trajectory=int(trajectory)))
        entry["pairs"] = arr.tolist()
    with file_lock(root / ANNOTATIONS_LOCK):
        data = read_annotations(root)
        data["trajectories"][str(int(trajectory))] = entry
        write_json_atomic(root / ANNOTATIONS, data)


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
        columns = (("pairs", ds.pairs.numpy(), np.int64), ("annotated", ds.annotated.numpy(), np.bool_))
        for name, values, dtype in columns:
            spec = write_array(root, name, dtype, tuple(values.shape[1:]), lambda f, v=values: f.append(v))
            if arrays[name]["file"] != spec["file"]:
                old_files.append(arrays[name]["file"])
            arrays[name] = spec
        manifest["arrays"] = arrays
        manifest["num_pairs"] = len(ds.pairs)
        manifest["checksum"] = manifest_checksum(manifest)
        del ds
        write_json_atomic(root / MANIFEST, manifest)
        fsync_dir(root)
        for name in [ANNOTATIONS, *old_files]:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(root / name)


def _extend_array(root: Path, name: str, spec: Mapping[str, Any], rows: np.ndarray) -> dict[str, Any]:
    """Write ``old file + rows`` as a new, fully hashed array file ``<name>-<sha12>.bin``; returns its spec."""
    dtype, shape = np.dtype(spec["dtype"]), [int(s) for s in spec["shape"]]

    def fill(f) -> None:
        with open(root / spec["file"], "rb") as old:
            while block := old.read(1 << 22):
                f.append_bytes(block, 0)
        f.rows = shape[0]
        f.append(rows)

    return write_array(root, name, dtype, tuple(shape[1:]), fill)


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
            arr = sorted_unique(check_pairs(pairs, length, trajectory=i))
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
        manifest["checksum"] = manifest_checksum(manifest)
        write_json_atomic(root / MANIFEST, manifest)
        fsync_dir(root)
        for name in old_files:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(root / name)
    return i
