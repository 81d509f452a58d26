"""On-disk cache of demonstration TensorDicts (memory-mapped), validated before every use.

Layout: ``<root>/<task>-n<n>-T<max_steps>-s<seed>-<hash>/`` holds the files of ``TensorDict.memmap`` plus
``manifest.json`` (the cache key, every tensor's shape, dtype and sha256, and the per-task statistics). An
entry is written to a temporary sibling folder and renamed into place, so readers never see half an entry.
Anything wrong with an entry (missing or truncated files, other shapes, another key, a checksum mismatch) makes
:func:`load` return ``None`` with a warning, and the caller rebuilds it.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import warnings
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict

from configs.run import atomic_folder
from envs import cache_root

DEMO_FORMAT_VERSION = 1
"""Bump when the way demonstrations are collected or stored changes; old entries then miss."""

MANIFEST = "manifest.json"


def default_cache_dir() -> Path:
    """``$LONGHORIZON_CACHE/demos`` if the variable is set, else ``~/.cache/longhorizon/demos``."""
    return cache_root() / "demos"


def cache_key(*, task: str, n: int, max_steps: int, seed: int) -> dict[str, Any]:
    """Everything a cached entry depends on: the request plus simulator and code versions."""
    return {
        "task": task,
        "n": int(n),
        "max_steps": int(max_steps),
        "seed": int(seed),
        "metaworld": importlib.metadata.version("metaworld"),
        "mujoco": importlib.metadata.version("mujoco"),
        "format": DEMO_FORMAT_VERSION,
    }


def entry_dir(root: Path, key: dict[str, Any]) -> Path:
    """Folder of the entry for ``key`` under ``root``."""
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    return Path(root) / f"{key['task']}-n{key['n']}-T{key['max_steps']}-s{key['seed']}-{digest}"


def _checksum(tensor: torch.Tensor) -> str:
    return hashlib.sha256(tensor.contiguous().view(torch.uint8).numpy().tobytes()).hexdigest()


def _describe(td: TensorDict) -> dict[str, dict[str, Any]]:
    return {
        k: {"shape": list(v.shape), "dtype": str(v.dtype), "sha256": _checksum(v)}
        for k, v in sorted(td.items())
    }


def load(root: Path, key: dict[str, Any]) -> tuple[TensorDict, dict[str, Any]] | None:
    """Load and validate the entry for ``key``.

    Args:
        root: cache root.
        key: from :func:`cache_key`.

    Returns:
        ``(in-memory TensorDict, stats)``, or ``None`` if there is no valid entry (a warning says why when an
        entry exists but is corrupt or stale).
    """
    path = entry_dir(root, key)
    if not path.exists():
        return None
    try:
        manifest = json.loads((path / MANIFEST).read_text())
        if manifest["key"] != key:
            raise ValueError(f"manifest key {manifest['key']} != {key}")
        # Check sizes before mapping: a truncated memmap would otherwise fault on first access.
        for name, desc in manifest["tensors"].items():
            itemsize = torch.empty((), dtype=getattr(torch, desc["dtype"].removeprefix("torch."))).element_size()
            expected = itemsize * int(torch.tensor(desc["shape"]).prod())
            size = (path / f"{name}.memmap").stat().st_size
            if size != expected:
                raise ValueError(f"{name}.memmap has {size} bytes, expected {expected}")
        td = TensorDict.load_memmap(path).clone()  # plain memory: callers may edit it freely
        if _describe(td) != manifest["tensors"]:
            raise ValueError("tensor shapes, dtypes or checksums differ from the manifest")
        return td, manifest["stats"]
    except Exception as err:  # any damage at all means rebuild, never use
        warnings.warn(f"demonstration cache entry {path} is corrupt or stale ({err}); rebuilding it", stacklevel=2)
        return None


def save(root: Path, key: dict[str, Any], td: TensorDict, stats: dict[str, Any]) -> Path:
    """Write ``td`` as the entry for ``key`` atomically (temporary folder, then rename).

    Args:
        root: cache root (created if needed).
        key: from :func:`cache_key`.
        td: the demonstrations.
        stats: per-task statistics kept in the manifest.

    Returns:
        The entry folder.
    """
    path = entry_dir(root, key)
    with atomic_folder(path) as tmp:  # replaces a corrupt or stale entry under the same name
        td.memmap(tmp)
        manifest = {"key": key, "tensors": _describe(td), "stats": stats}
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=1, sort_keys=True))
    return path
