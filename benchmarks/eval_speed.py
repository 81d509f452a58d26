"""Evaluation throughput: EvalPool with every worker (batched policy path) against one raw Meta-World env.

Both sides step the CW10 tasks for full 200-step episodes with a zero policy (it never succeeds, so no episode
stops early). The pool's number counts every env step its batched policy produced actions for; the raw env
steps the unwrapped Meta-World class alone in this process with no policy at all.

Usage: python benchmarks/eval_speed.py [--episodes 8] [--workers N] [--rounds 3]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import torch
from metaworld.env_dict import ALL_V3_ENVIRONMENTS

from envs.metaworld import EvalPool, get_benchmark


def raw_steps_per_second(tasks: tuple[str, ...], steps: int = 200) -> float:
    """One Meta-World env per task, stepped alone in this process (MT1-style set-up, no wrappers)."""
    total, elapsed = 0, 0.0
    for task in tasks:
        env = ALL_V3_ENVIRONMENTS[task]()
        env._partially_observable, env._freeze_rand_vec, env._set_task_called = False, False, True
        env.max_path_length = steps
        env.reset()
        action = np.zeros(4)
        start = time.perf_counter()
        for _ in range(steps):
            env.step(action)
        elapsed += time.perf_counter() - start
        total += steps
    return total / elapsed


def independent_steps_per_second(tasks: tuple[str, ...], workers: int) -> float:
    """Upper bound for the pool: ``workers`` raw envs stepping at once in separate processes, no IPC at all."""
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as ex:
        list(ex.map(raw_steps_per_second, [tasks[:1]] * workers))  # warm the processes
        rates = list(ex.map(raw_steps_per_second, [tasks] * workers))
    return sum(rates)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=8, help="episodes per task")
    parser.add_argument("--workers", type=int, default=os.cpu_count())
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    tasks = get_benchmark("cw10").tasks
    steps = 0

    def zero(obs: torch.Tensor, task_ids: torch.Tensor) -> torch.Tensor:
        nonlocal steps
        steps += len(obs)
        return torch.zeros(len(obs), 4)

    parser_rounds = args.rounds
    raws, pooled = [], []
    start = time.perf_counter()
    with EvalPool(workers=args.workers) as pool:
        kw = dict(tasks=tasks, task_ids=range(len(tasks)), episodes=args.episodes, seed=0)
        pool.evaluate(zero, **kw)  # cold: worker start-up and simulator construction
        cold = time.perf_counter() - start
        # Alternate the two measurements and keep the best of each: this machine is shared.
        for _ in range(parser_rounds):
            raws.append(raw_steps_per_second(tasks))
            steps, start = 0, time.perf_counter()
            pool.evaluate(zero, **kw)
            pooled.append(steps / (time.perf_counter() - start))
    print(f"cpu cores: {os.cpu_count()}, workers: {args.workers}, episodes: {len(tasks)} x {args.episodes}, "
          f"load average: {os.getloadavg()[0]:.1f}")
    print(f"raw single env:        {max(raws):8.0f} steps/s  (rounds: {', '.join(f'{r:.0f}' for r in raws)})")
    print(f"EvalPool, warm:        {max(pooled):8.0f} steps/s  (rounds: {', '.join(f'{r:.0f}' for r in pooled)})")
    print(f"EvalPool first call:   {cold:8.1f} s including start-up")
    independent = independent_steps_per_second(tasks, args.workers)
    print(f"{args.workers} raw envs in parallel: {independent:8.0f} steps/s  (separate processes, no IPC: the ceiling)")
    print(f"ratio pool / raw:      {max(pooled) / max(raws):8.2f}")
    print(f"ratio pool / ceiling:  {max(pooled) / independent:8.2f}")


if __name__ == "__main__":
    main()
