"""Reading a dataset folder: validation, memory mapping, the annotation side file merged, padded batches."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import MemoryMappedTensor, TensorDict

from configs.keys import (
    ACTION,
    ANNOTATED,
    INDEX,
    LENGTH,
    OBS,
    PAIR_COUNT,
    PAIRS,
    RECALL_TOKENS,
)
from memory.data.format import (
    ANNOTATIONS,
    ANNOTATIONS_FORMAT,
    FORMAT,
    MANIFEST,
    VERSION,
    DatasetError,
    check_pairs,
    check_table,
    manifest_checksum,
    sha256_file,
    sorted_unique,
)
from memory.data.tasks import TASKS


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
            {OBS: self.observations[start : start + length].clone(),
             ACTION: self.actions[start : start + length].clone()},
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
                OBS: obs,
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

    def with_pairs(self, pairs: torch.Tensor, annotated: torch.Tensor, **manifest_updates: Any) -> DemoDataset:
        """A copy sharing the steps, with another pairs table and annotated flags (validated)."""
        pairs = torch.as_tensor(pairs, dtype=torch.long).reshape(-1, 3)
        if len(pairs):
            order = torch.from_numpy(np.lexsort((pairs[:, 1].numpy(), pairs[:, 2].numpy(), pairs[:, 0].numpy())))
            pairs = pairs[order]
        check_table(pairs.numpy(), self.lengths.numpy())
        manifest = {**self.manifest, **manifest_updates, "num_pairs": len(pairs)}
        return dataclasses.replace(
            self, manifest=manifest, pairs=pairs, annotated=torch.as_tensor(annotated, dtype=torch.bool).clone(),
            root=None,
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


def map_array(root: Path, spec: Mapping[str, Any], verify: bool) -> torch.Tensor:
    path = root / spec["file"]
    if not path.is_file():
        raise DatasetError(f"{root}: missing array file {spec['file']}")
    dtype = np.dtype(spec["dtype"])
    shape = [int(s) for s in spec["shape"]]
    expected = int(np.prod(shape)) * dtype.itemsize
    size = path.stat().st_size
    if size != expected:
        raise DatasetError(f"{root}: {spec['file']} holds {size} bytes, expected {expected} for shape {shape} {dtype}")
    if verify and sha256_file(path) != spec["sha256"]:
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
            arr = sorted_unique(check_pairs(new, int(lengths[i]), trajectory=i))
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
    if verify and manifest.get("checksum") != manifest_checksum(manifest):
        raise DatasetError(f"{path}: manifest checksum mismatch (edited by hand?)")
    arrays = manifest["arrays"]
    names = ("observations", "actions", "offsets", "lengths", "seeds", "success", "annotated", "pairs")
    for name in names:
        if name not in arrays:
            raise DatasetError(f"{path}: no array {name!r} listed")
    t = {name: map_array(root, arrays[name], verify) for name in names}
    m, n = int(manifest["num_trajectories"]), int(manifest["num_steps"])
    obs_shape = [int(s) for s in manifest["obs_shape"]]
    if list(t["observations"].shape) != [n, *obs_shape]:
        raise DatasetError(f"{root}: observations of shape {list(t['observations'].shape)}, "
                           f"manifest says {[n, *obs_shape]}")
    if str(t["observations"].dtype).removeprefix("torch.") != np.dtype(manifest["obs_dtype"]).name:
        raise DatasetError(f"{root}: observations of dtype {t['observations'].dtype}, "
                           f"manifest says {manifest['obs_dtype']}")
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
        raise DatasetError(f"trajectory {i}, step {step - int(offsets[i])}: action {int(actions[step])} "
                           f"not in [0, {a})")
    pairs = t["pairs"].numpy()
    check_table(pairs, lengths)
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
