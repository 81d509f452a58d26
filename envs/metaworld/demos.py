"""Expert demonstrations from Meta-World's scripted policies, collected in parallel and cached on disk.

Choices (thesis ch. 2: 100 trajectories per task, at most 200 steps):
    * Only successful rollouts are kept; failed ones are discarded, never padded. Attempt ``k`` of a task runs
      from ``episode_seed(seed, task, k, "demo")`` and the demonstrations are the first ``n`` successful attempts
      in attempt order, so the data do not depend on the number of workers.
    * A trajectory stops at its first success (the step whose ``info["success"]`` is true is the last one
      stored), as the reference implementation did; nothing after success is recorded.
    * ``action`` holds the scripted policy's raw, unclipped output (it can leave [-1, 1]; Meta-World clips it
      when stepping). The training side normalises or clips.
    * ``observation[j]`` is the observation the action ``action[j]`` was taken from.

Examples:
    >>> td = collect_demonstrations("reach-v3", n=2, seed=0, workers=1, progress=False)  # doctest: +SKIP
    >>> demo_stats(td)["successes"]  # doctest: +SKIP
    2
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import warnings
from collections.abc import Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from configs.keys import ACTION, ATTEMPT, LENGTH, OBS, TIMESTEP, TRAJECTORY
from envs.metaworld import cache
from envs.metaworld.benchmarks import canonical_task
from envs.metaworld.env import MAX_EPISODE_STEPS, quiet_metaworld_warnings
from envs.metaworld.workers import _init_worker, demo_attempts

DEMO_KEYS = (OBS, ACTION, TIMESTEP, TRAJECTORY, LENGTH, ATTEMPT)
"""Keys of a demonstration TensorDict (batch ``[total_steps]``):
``observation`` f32 [39], ``action`` f32 [4] (raw), ``timestep`` i64 (0-based step in its trajectory),
``trajectory`` i64 (0..n-1), ``length`` i64 (its trajectory's length, per step), ``attempt`` i64 (the attempt
index whose seed produced it; ``attempt.max() + 1`` attempts were needed)."""

_CHUNK = 4  # attempts per worker job: small enough to balance, large enough to amortise pickling


def _to_tensordict(trajectories: list[tuple[int, np.ndarray, np.ndarray]]) -> TensorDict:
    lengths = [len(obs) for _, obs, _ in trajectories]
    rep = lambda values: torch.repeat_interleave(torch.tensor(values, dtype=torch.int64), torch.tensor(lengths))  # noqa: E731
    return TensorDict(
        {
            OBS: torch.from_numpy(np.concatenate([o for _, o, _ in trajectories])).float(),
            ACTION: torch.from_numpy(np.concatenate([a for _, _, a in trajectories])).float(),
            TIMESTEP: torch.cat([torch.arange(n, dtype=torch.int64) for n in lengths]),
            TRAJECTORY: rep(list(range(len(trajectories)))),
            LENGTH: rep(lengths),
            ATTEMPT: rep([k for k, _, _ in trajectories]),
        },
        batch_size=[sum(lengths)],
    )


def demo_stats(td: TensorDict) -> dict[str, Any]:
    """Per-task statistics of a demonstration TensorDict.

    Args:
        td: from :func:`collect_demonstrations`.

    Returns:
        ``successes`` (trajectories), ``attempts`` (rollouts needed to get them), ``max_length`` (the true
        maximum trajectory length), ``min_length`` and ``mean_length``.
    """
    first = td[TIMESTEP] == 0
    lengths = td[LENGTH][first]
    return {
        "successes": int(first.sum()),
        "attempts": int(td[ATTEMPT].max()) + 1 if td.numel() else 0,
        "max_length": int(lengths.max()) if lengths.numel() else 0,
        "min_length": int(lengths.min()) if lengths.numel() else 0,
        "mean_length": round(float(lengths.float().mean()), 2) if lengths.numel() else 0.0,
    }


def _rollout(task: str, *, n: int, max_steps: int, seed: int, workers: int, progress: bool) -> TensorDict:
    max_attempts = 10 * n + 100
    done: dict[int, tuple[bool, Any, Any]] = {}
    bar = tqdm(total=n, desc=f"demos {task}", disable=not progress, leave=False)

    def absorb(results: list[tuple]) -> None:
        for k, ok, obs, act in results:
            done[k] = (ok, obs, act)
        bar.n = min(n, sum(ok for ok, _, _ in done.values()))
        bar.refresh()

    def enough() -> bool:
        return sum(ok for ok, _, _ in done.values()) >= n

    next_attempt = 0
    try:
        if workers <= 1:  # in-process: no start-up cost, same attempts and seeds as the pool
            with warnings.catch_warnings():
                quiet_metaworld_warnings()
                while not enough() and next_attempt < max_attempts:
                    absorb(demo_attempts(task, seed, list(range(next_attempt, next_attempt + _CHUNK)), max_steps))
                    next_attempt += _CHUNK
        else:
            ctx = mp.get_context("spawn")
            with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker) as pool:
                pending: set[Future] = set()
                while True:
                    # Keep every worker busy until the finished attempts hold n successes; then drain, so the
                    # finished attempts form a prefix 0..next_attempt-1 whatever the worker count.
                    while not enough() and len(pending) < 2 * workers and next_attempt < max_attempts:
                        chunk = list(range(next_attempt, next_attempt + _CHUNK))
                        pending.add(pool.submit(demo_attempts, task, seed, chunk, max_steps))
                        next_attempt += _CHUNK
                    if not pending:
                        break
                    finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for future in finished:
                        absorb(future.result())
    finally:
        bar.close()
    successes = [(k, obs, act) for k, (ok, obs, act) in sorted(done.items()) if ok][:n]
    if len(successes) < n:
        raise RuntimeError(f"{task}: only {len(successes)} of {n} scripted rollouts succeeded in {max_attempts} "
                           "attempts")
    return _to_tensordict(successes)


def collect_demonstrations(
    task: str,
    *,
    n: int = 100,
    max_steps: int = MAX_EPISODE_STEPS,
    seed: int,
    workers: int | None = None,
    cache_dir: Path | str | None = None,
    progress: bool = True,
) -> TensorDict:
    """``n`` successful scripted-expert trajectories of ``task``, flat by step (see :data:`DEMO_KEYS`).

    Args:
        task: Meta-World v3 task name.
        n: number of successful trajectories.
        max_steps: a rollout without success within this many steps is discarded.
        seed: base seed; same seed, same demonstrations, for any ``workers``.
        workers: worker processes (spawned; simulators built inside them); default every core; 1 runs in this
            process.
        cache_dir: cache root; default :func:`envs.metaworld.cache.default_cache_dir`.
        progress: show a tqdm bar.

    Returns:
        An in-memory TensorDict of batch ``[total_steps]``, trajectories in order.
    """
    task = canonical_task(task)
    root = Path(cache_dir) if cache_dir is not None else cache.default_cache_dir()
    key = cache.cache_key(task=task, n=n, max_steps=max_steps, seed=seed)
    hit = cache.load(root, key)
    if hit is not None:
        return hit[0]
    workers = workers or os.cpu_count() or 1
    td = _rollout(task, n=n, max_steps=max_steps, seed=seed, workers=workers, progress=progress)
    try:
        cache.save(root, key, td, demo_stats(td))
    except OSError as err:  # an unwritable cache costs a recollection next time, not this run
        warnings.warn(f"could not cache demonstrations under {root}: {err}", stacklevel=2)
    return td


def _main(argv: Sequence[str] | None = None) -> None:
    from envs.metaworld.benchmarks import BENCHMARK_NAMES, get_benchmark

    parser = argparse.ArgumentParser(description="Collect (and cache) scripted demonstrations; print statistics.")
    parser.add_argument("--benchmark", default="cw10", choices=BENCHMARK_NAMES)
    parser.add_argument("--tasks", default=None, help="comma-separated tasks for --benchmark custom")
    parser.add_argument("--n", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--write-max-lengths", type=Path, default=None, help="write a YAML table here")
    args = parser.parse_args(argv)
    bench = get_benchmark(args.benchmark, args.tasks)
    table = {}
    for task in bench.tasks:
        stats = demo_stats(collect_demonstrations(task, n=args.n, seed=args.seed, workers=args.workers))
        table[task] = stats
        print(f"{task:24s} " + " ".join(f"{k}={v}" for k, v in stats.items()), flush=True)
    if args.write_max_lengths is not None:
        import yaml

        header = (
            f"# Scripted-expert demonstrations per task (n={args.n}, seed={args.seed}, max_steps={MAX_EPISODE_STEPS},\n"
            f"# stopped at first success), written by `python -m envs.metaworld.demos --write-max-lengths`.\n"
        )
        args.write_max_lengths.write_text(header + yaml.safe_dump(table, sort_keys=False))


if __name__ == "__main__":
    _main()
