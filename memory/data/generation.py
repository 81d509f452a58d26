"""Generating datasets of expert demonstrations in parallel worker processes, cached by what made them."""

from __future__ import annotations

import contextlib
import hashlib
import importlib.metadata
import importlib.util
import json
import multiprocessing
import os
import warnings
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from configs.run import progress_meter
from envs import cache_root
from memory.data.annotations import file_lock
from memory.data.format import SEED_STRIDE, VERSION, DatasetError
from memory.data.reader import DemoDataset, load_dataset
from memory.data.tasks import TASKS, num_actions_of, resolve_ref
from memory.data.writer import DatasetWriter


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
        env_kwargs = dict(resolve_ref(spec.settings)(producer_task, env_kwargs))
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
    ep = resolve_ref(producer)(producer_task, seed=seed, env_kwargs=env_kwargs or None)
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
    progress: bool | str = True,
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
        progress: True: a tqdm bar; ``"lines"``: a plain line at every tenth (a background log); False: nothing.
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
                      workers: int | None, progress: bool | str, num_actions: int | None) -> DemoDataset:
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
    bar = progress_meter(n, f"expert demonstrations ({task})", "traj", progress)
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
                    num_actions=num_actions or num_actions_of(task, env_kwargs),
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
