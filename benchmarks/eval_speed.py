"""Evaluation throughput: EvalPool with every worker (batched policy path) against one raw Meta-World env.

Both sides step the CW10 tasks for full 200-step episodes with a zero policy (it never succeeds, so no episode
stops early). The pool's number counts every env step its batched policy produced actions for; the raw env
steps the unwrapped Meta-World class alone in this process with no policy at all (no resets either). The two
alternate ``--rounds`` times, best of each. Besides steps per wall second it counts CPU seconds (this process and,
from /proc, the workers'), so that on a shared machine the pool's work per step can be told from the cores it got:
the CPU ratio is what W workers would give against W raw envs on W cores of their own.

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


def _cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a process (Linux /proc; 0 elsewhere)."""
    try:
        fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def raw_steps_per_second(tasks: tuple[str, ...], steps: int = 200, clock=time.perf_counter) -> float:
    """One Meta-World env per task, stepped alone in this process (MT1-style set-up, no wrappers)."""
    total, elapsed = 0, 0.0
    for task in tasks:
        env = ALL_V3_ENVIRONMENTS[task]()
        env._partially_observable, env._freeze_rand_vec, env._set_task_called = False, False, True
        env.max_path_length = steps
        env.reset()
        action = np.zeros(4)
        start = clock()
        for _ in range(steps):
            env.step(action)
        elapsed += clock() - start
        total += steps
    return total / elapsed


def independent_steps_per_second(tasks: tuple[str, ...], workers: int) -> float:
    """Upper bound for the pool: ``workers`` raw envs stepping at once in separate processes, no IPC at all."""
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as ex:
        list(ex.map(raw_steps_per_second, [tasks[:1]] * workers))  # warm the processes
        rates = list(ex.map(raw_steps_per_second, [tasks] * workers))
    return sum(rates)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     epilog=__doc__.split("\n\n", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=8, help="episodes per task")
    parser.add_argument("--workers", type=int, default=os.cpu_count())
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--envs-per-task", type=int, default=None,
                        help="concurrent episodes per task (default EvalPool's: max(2, ceil(32 / tasks)))")
    args = parser.parse_args()
    tasks = get_benchmark("cw10").tasks
    steps = 0

    def zero(obs: torch.Tensor, task_ids: torch.Tensor) -> torch.Tensor:
        nonlocal steps
        steps += len(obs)
        return torch.zeros(len(obs), 4)

    load = os.getloadavg()[0]
    raws, raws_cpu, pooled, pooled_cpu = [], [], [], []
    start = time.perf_counter()
    with EvalPool(workers=args.workers, envs_per_task=args.envs_per_task) as pool:
        kw = dict(tasks=tasks, task_ids=range(len(tasks)), episodes=args.episodes, seed=0)
        pool.evaluate(zero, **kw)  # cold: worker start-up and simulator construction
        cold = time.perf_counter() - start
        pids = [p.pid for p in pool._processes]
        # Alternate the two measurements and keep the best of each: this machine is shared.
        for _ in range(args.rounds):
            raws.append(raw_steps_per_second(tasks))
            raws_cpu.append(raw_steps_per_second(tasks, clock=time.process_time))
            cpu0 = time.process_time() + sum(_cpu_seconds(p) for p in pids)
            steps, start = 0, time.perf_counter()
            pool.evaluate(zero, **kw)
            pooled.append(steps / (time.perf_counter() - start))
            pooled_cpu.append(steps / (time.process_time() + sum(_cpu_seconds(p) for p in pids) - cpu0))
    w, raw, raw_cpu = args.workers, max(raws), max(raws_cpu)
    print(f"cpu cores: {os.cpu_count()}, workers: {w}, episodes: {len(tasks)} x {args.episodes}, "
          f"envs per task: {args.envs_per_task or 'default'}, "
          f"load average: {load:.1f} before, {os.getloadavg()[0]:.1f} after")
    print(f"raw single env:        {raw:8.0f} steps/s, {raw_cpu:6.0f} steps/CPU-s  (rounds: "
          f"{', '.join(f'{r:.0f}' for r in raws)})")
    print(f"EvalPool, warm:        {max(pooled):8.0f} steps/s, {max(pooled_cpu):6.0f} steps/CPU-s  (rounds: "
          f"{', '.join(f'{r:.0f}' for r in pooled)})")
    print(f"EvalPool first call:   {cold:8.1f} s including start-up")
    independent = independent_steps_per_second(tasks, w)
    print(f"{w} raw envs in parallel: {independent:8.0f} steps/s  (separate processes, no IPC: the ceiling)")
    print(f"ratio pool / ({w} x raw):  {max(pooled) / (w * raw):8.2f}   (1.0: perfect scaling with the workers)")
    print(f"ratio pool / ceiling:    {max(pooled) / independent:8.2f}")
    print(f"CPU ratio pool / raw:    {max(pooled_cpu) / raw_cpu:8.2f}   (work per step, whatever cores the load left)")


if __name__ == "__main__":
    main()
