"""Writing a new dataset folder: trajectories streamed in, the folder appearing complete only at the end."""

from __future__ import annotations

import shutil
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from configs.run import fsync_dir, replace_dir, write_json_atomic
from memory.data.format import (
    FORMAT,
    MANIFEST,
    VERSION,
    ArrayFile,
    DatasetError,
    check_pairs,
    manifest_checksum,
    sorted_unique,
)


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
            "observations": ArrayFile(self.tmp / "observations.bin", self.obs_dtype, self.obs_shape),
            "actions": ArrayFile(self.tmp / "actions.bin", np.int64, ()),
            "pairs": ArrayFile(self.tmp / "pairs.bin", np.int64, (3,)),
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
            arr = sorted_unique(check_pairs(pairs, length, trajectory=i))
            self.files["pairs"].append(np.concatenate([np.full((len(arr), 1), i, np.int64), arr], axis=1))
        self.offsets.append(self.steps)
        self.lengths.append(length)
        self.seeds.append(int(seed))
        self.success.append(bool(success))
        self.annotated.append(pairs is not None)
        self.steps += length
        return i

    def _small(self, name: str, values: list, dtype: Any) -> dict[str, Any]:
        f = ArrayFile(self.tmp / f"{name}.bin", dtype, ())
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
        manifest["checksum"] = manifest_checksum(manifest)
        write_json_atomic(self.tmp / MANIFEST, manifest)
        fsync_dir(self.tmp)
        replace_dir(self.tmp, self.root)
        return self.root

    def abort(self) -> None:
        """Drop the temporary folder."""
        for f in self.files.values():
            if not f.file.closed:
                f.file.close()
        shutil.rmtree(self.tmp, ignore_errors=True)

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
