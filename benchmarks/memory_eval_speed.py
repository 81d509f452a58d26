"""Memory-task rollouts (``memory.rollout.evaluate``) against one raw env stepped alone, in one run.

The sibling of ``eval_speed.py`` for the memory chapter, where every Memory Gym env is a process of its own. The
policy is a one-layer, 16-wide Transformer with random weights, so that what is measured is the rollout machinery
(processes, pipes, the wave's lock step) rather than the model. Paths, alternated ``--rounds`` times (best of each):

- raw: one env of the task in this process, uniform random actions, reset at every episode end;
- workers: ``evaluate(..., workers=W)``: W worker processes, each stepping its wave of envs (one process each),
  and the same with one worker, so that the scaling with the cores is read with the policy's cost on both sides;
- in-process, warm: ``evaluate(..., workers=0)`` with the envs kept from the call before, as the training-time
  estimate (``callbacks.memory_eval.RolloutSuccess``) runs it;
- and once, in-process cold: the same with envs started for the call.

It prints env steps per second of each and the ratio of the workers' to W raw envs (1.0: perfect scaling), and for
the worker paths how many of the machine's cores were busy during the call (from ``/proc/stat``, so run it on an
otherwise idle machine): one worker whose env processes already keep more than one core busy cannot be doubled by
a second worker on two cores.

Usage::

    python benchmarks/memory_eval_speed.py [--task mortar-mayhem] [--trials 64] [--wave 16] [--workers N]
"""

from __future__ import annotations

import argparse
import inspect
import os
import time

import numpy as np
import torch

from memory.data.tasks import TASKS, make_task_env
from memory.module import build_policy
from memory.rollout import close_envs, eval_seeds, evaluate


def raw_steps_per_second(task: str, env_kwargs: dict, steps: int) -> float:
    """One env of ``task`` stepped alone in this process with random actions (resets included)."""
    from envs.memorygym import TASKS as MEMORY_GYM
    from envs.memorygym import make_local_env

    env = make_local_env(task, **env_kwargs) if task in MEMORY_GYM else make_task_env(task, **env_kwargs)
    rng = np.random.default_rng(0)
    n = int(env.action_space.n)
    try:
        env.reset(seed=0)
        start = time.perf_counter()
        for k in range(steps):
            _, _, terminated, truncated, _ = env.step(int(rng.integers(n)))
            if terminated or truncated:
                env.reset(seed=k)
        return steps / (time.perf_counter() - start)
    finally:
        env.close()


def busy_seconds() -> float:
    """CPU seconds all cores of the machine have been busy so far (Linux ``/proc/stat``; 0 elsewhere)."""
    try:
        with open("/proc/stat") as f:
            fields = [int(v) for v in f.readline().split()[1:]]
    except OSError:
        return 0.0
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)  # idle + iowait
    return (sum(fields[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                epilog=__doc__.split("\n\n", 1)[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="mortar-mayhem", choices=sorted(TASKS))
    p.add_argument("--frame-size", type=int, default=None, help="Memory Gym frame_size (84 or 42; default 84)")
    p.add_argument("--trials", type=int, default=64, help="episodes per evaluate call")
    p.add_argument("--wave", type=int, default=16, help="episodes stepped together (the Memory Gym presets' 16)")
    p.add_argument("--workers", type=int, default=os.cpu_count())
    p.add_argument("--raw-steps", type=int, default=1000)
    p.add_argument("--rounds", type=int, default=2)
    args = p.parse_args()
    torch.set_num_threads(1)
    env_kwargs = {} if args.frame_size is None else {"frame_size": args.frame_size}
    probe = make_task_env(args.task, **env_kwargs)
    shape, actions = tuple(probe.observation_space.shape), int(probe.action_space.n)
    bound = int(getattr(probe, "max_steps", 512))
    probe.close()
    kind = "nature" if len(shape) == 3 and shape[-1] == 3 and shape[0] > 7 else "minigrid"
    spec = {"kind": kind, "num_actions": actions, "d_model": 16, "n_layers": 1, "n_heads": 1, "d_ff": 16,
            "dropout": 0.0, "max_steps": bound + 1, **({"obs_shape": shape} if kind == "nature" else {})}
    torch.manual_seed(0)
    model = build_policy(spec).eval()
    state = model.state_dict()
    seeds = eval_seeds(1, args.trials)
    keeps_envs = "envs" in inspect.signature(evaluate).parameters

    def pooled(workers: int, envs: list | None = None) -> tuple[float, float]:
        """Env steps per second of one evaluate call, and the machine's cores busy during it."""
        kw = {"envs": envs} if envs is not None else {}
        start, busy = time.perf_counter(), busy_seconds()
        r = evaluate(spec, state, task=args.task, env_kwargs=env_kwargs, seeds=seeds, workers=workers,
                     wave=args.wave, model=model, **kw)
        wall = time.perf_counter() - start
        return r["mean_steps"] * r["trials"] / wall, (busy_seconds() - busy) / wall

    load = os.getloadavg()[0]
    cold, _ = pooled(0)
    kept: list = []
    if keeps_envs:
        pooled(0, kept)  # starts the envs it keeps
    raw = 0.0
    best = {"workers": (0.0, 0.0), "one worker": (0.0, 0.0), "warm": (0.0, 0.0)}  # (steps/s, cores) of the best
    try:
        for _ in range(args.rounds):
            raw = max(raw, raw_steps_per_second(args.task, env_kwargs, args.raw_steps))
            best["workers"] = max(best["workers"], pooled(args.workers))
            if args.workers > 1:
                best["one worker"] = max(best["one worker"], pooled(1))
            if keeps_envs:
                best["warm"] = max(best["warm"], pooled(0, kept))
    finally:
        close_envs(kept)
    (workers, workers_cores), (one, one_cores), (warm, _) = best["workers"], best["one worker"], best["warm"]
    print(f"{args.task} {shape}, {args.trials} trials in waves of {args.wave}, best of {args.rounds}; "
          f"load average {load:.1f} before, {os.getloadavg()[0]:.1f} after, {os.cpu_count()} cores")
    print(f"  raw env alone               {raw:8.0f} steps/s")
    print(f"  evaluate, {args.workers} workers          {workers:8.0f} steps/s   "
          f"ratio to {args.workers} raw envs {workers / (args.workers * raw):.2f}   {workers_cores:.2f} cores busy")
    if args.workers > 1:
        print(f"  evaluate, 1 worker              {one:8.0f} steps/s   ratio of {args.workers} "
              f"workers to {args.workers} x 1 worker {workers / (args.workers * one):.2f} "
              f"(the scaling with the cores, the policy's cost included)   {one_cores:.2f} cores busy")
    if keeps_envs:
        print(f"  evaluate in-process, warm   {warm:8.0f} steps/s   ratio to 1 raw env {warm / raw:.2f}")
    print(f"  evaluate in-process, cold   {cold:8.0f} steps/s   (envs started for the call)")


if __name__ == "__main__":
    main()
