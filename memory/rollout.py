"""Success rate of a trained policy by rollouts in the real environment, in worker processes, with the KV cache.

Each worker process holds one copy of the policy (one torch thread) and a wave of environments; it steps the whole
wave together, choosing greedy (argmax) actions with incremental decoding (:meth:`MemoryTransformer.step` and its
key-value cache), and drops finished episodes from the cache as they end. Workers take chunks of trial seeds from a
queue, so every core is busy until the last chunk. Policies live in the workers rather than in the main process
because on the CPU the model step and the env step cost about the same, so splitting them across a pipe would only
add latency; ``workers=0`` runs everything in this process (on the model's device), which is what a GPU run uses.

Trial ``k`` of run seed ``r`` resets its environment with seed ``EVAL_SEED_BASE + r * SEED_STRIDE + k``
(:mod:`memory.data`), disjoint from every training seed, and the same for every method, so two runs are compared on
the same episodes and a resumed run evaluates exactly what the uninterrupted one did.

Examples:
    >>> result = evaluate(module.model_spec, module.model.state_dict(), task="hallway",
    ...                   env_kwargs={"length": 5}, seeds=eval_seeds(1, 100))  # doctest: +SKIP
    >>> result["success_rate"]  # doctest: +SKIP
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch

from configs.run import progress_meter
from memory.cache import CacheBudget
from memory.data.format import EVAL_SEED_BASE, SEED_STRIDE
from memory.data.tasks import make_task_env


def eval_seeds(run_seed: int, trials: int) -> list[int]:
    """The env seeds of ``trials`` evaluation episodes of run seed ``run_seed`` (disjoint from training seeds)."""
    if not 0 <= trials < SEED_STRIDE:
        raise ValueError(f"trials must be in [0, {SEED_STRIDE}), got {trials}")
    return [EVAL_SEED_BASE + int(run_seed) * SEED_STRIDE + k for k in range(trials)]


def _reset_all(envs: Sequence[Any], seeds: Sequence[int]) -> list[np.ndarray]:
    if all(hasattr(env, "reset_async") for env in envs):  # env processes reset side by side
        for env, seed in zip(envs, seeds):
            env.reset_async(seed=int(seed))
        return [env.reset_wait()[0] for env in envs]
    return [env.reset(seed=int(seed))[0] for env, seed in zip(envs, seeds)]


def _step_all(envs: Sequence[Any], actions: Sequence[int]) -> list[tuple]:
    if all(hasattr(env, "step_async") for env in envs):  # env processes step side by side
        for env, a in zip(envs, actions):
            env.step_async(a)
        return [env.step_wait() for env in envs]
    return [env.step(a) for env, a in zip(envs, actions)]


@torch.inference_mode()
def run_wave(
    model: torch.nn.Module,
    envs: Sequence[Any],
    seeds: Sequence[int],
    *,
    device: torch.device | str = "cpu",
    budget: CacheBudget | None = None,
) -> list[tuple[int, bool, int]]:
    """Run one episode per env, all in lock step, with greedy actions and the KV cache.

    Envs that live in processes of their own (``step_async``/``step_wait``, Memory Gym's) are sent every action of
    a step before any answer is read, so they step side by side.

    Args:
        model: a :class:`memory.model.MemoryTransformer` (put in eval mode here).
        envs: one env per seed (reused across waves; each is reset with its seed).
        seeds: the reset seeds.
        device: where the model runs.
        budget: bound the key-value cache (:class:`memory.cache.CacheBudget`); None keeps every token.

    Returns:
        ``[(seed, success, steps)]`` in the order of ``seeds``. An episode the model cannot continue (longer than its
        positional table) counts as a failure.
    """
    model.eval()
    n = len(seeds)
    obs = _reset_all(envs[:n], seeds)
    alive = list(range(n))  # env indices still running, in cache row order
    success = [False] * n
    steps = [0] * n
    max_steps = int(getattr(model, "max_steps", 1 << 30))
    bounds = [getattr(env, "max_steps", None) for env in envs[:n]]
    longest = max(bounds) if all(isinstance(b, int) for b in bounds) else max_steps
    cache = model.init_cache(n, max_steps=min(longest, max_steps), budget=budget)
    prev: torch.Tensor | None = None
    while alive:
        if cache.steps >= max_steps:
            break
        batch = torch.as_tensor(np.stack([obs[i] for i in alive]), device=device)
        actions = model.step(batch, cache, prev).argmax(-1)
        keep = []
        # One read of the actions for the whole wave (per element it would be a device sync each on a GPU).
        for row, (i, (o, _, terminated, truncated, info)) in enumerate(
                zip(alive, _step_all([envs[i] for i in alive], actions.tolist()))):
            steps[i] += 1
            obs[i] = o
            if terminated or truncated:
                success[i] = bool(info.get("success", False))
            else:
                keep.append(row)
        if len(keep) < len(alive):
            index = torch.as_tensor(keep, dtype=torch.long, device=device)
            cache.select(index)
            actions = actions[index]
            alive = [alive[row] for row in keep]
        prev = actions
    return [(int(seeds[i]), success[i], steps[i]) for i in range(n)]


def close_envs(envs: list[Any]) -> None:
    """Close and forget the envs an :func:`evaluate` call kept in ``envs``."""
    while envs:
        envs.pop().close()


# Worker state, set once per process by _init_worker.
_WORKER: dict[str, Any] = {}


def _init_worker(spec: Mapping[str, Any], state: Mapping[str, torch.Tensor], task: str, env_kwargs: dict,
                 budget: CacheBudget | None = None) -> None:
    torch.set_num_threads(1)
    os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    from memory.module import build_policy

    model = build_policy(spec)
    model.load_state_dict(state)
    model.eval()
    _WORKER.update(model=model, task=task, env_kwargs=env_kwargs, envs=[], budget=budget)


def _run_chunk(seeds: Sequence[int]) -> list[tuple[int, bool, int]]:
    envs = _WORKER["envs"]
    while len(envs) < len(seeds):
        envs.append(make_task_env(_WORKER["task"], **_WORKER["env_kwargs"]))
    return run_wave(_WORKER["model"], envs[: len(seeds)], seeds, budget=_WORKER["budget"])


def evaluate(
    spec: Mapping[str, Any],
    state_dict: Mapping[str, torch.Tensor],
    *,
    task: str,
    env_kwargs: Mapping[str, Any] | None,
    seeds: Sequence[int],
    workers: int | None = None,
    wave: int = 64,
    progress: bool | str = False,
    model: torch.nn.Module | None = None,
    envs: list[Any] | None = None,
    budget: CacheBudget | None = None,
    label: str | None = None,
) -> dict[str, Any]:
    """Success rate over ``len(seeds)`` trials.

    Args:
        spec: the model spec (:func:`memory.module.build_policy`).
        state_dict: its weights (copied to every worker once).
        task: a task registered in :data:`memory.data.tasks.TASKS`.
        env_kwargs: environment settings.
        seeds: one reset seed per trial (:func:`eval_seeds`).
        workers: worker processes (default: every core); ``0`` runs in this process, with ``model`` if given.
        wave: episodes stepped together per worker.
        progress: True: a tqdm bar over trials; ``"lines"``: a plain line at every tenth (a background log).
        model: for ``workers=0``, the model to use as is (e.g. on a GPU).
        envs: for ``workers=0``, a list to take the envs from and to keep the ones built here in, for the next
            call (the caller closes them: :func:`close_envs`); None builds them here and closes them at the end.
            A Memory Gym env is a process of its own, whose start costs far more than its episode.
        budget: bound the rollouts' key-value cache (:class:`memory.cache.CacheBudget`); None keeps every token.
        label: what the progress bar or lines say beside the task (e.g. the budget).

    Returns:
        ``{"success_rate", "trials", "successes", "mean_steps", "failed_seeds" (first 20)}``.
    """
    env_kwargs = dict(env_kwargs or {})
    seeds = [int(s) for s in seeds]
    if not seeds:
        return {"success_rate": float("nan"), "trials": 0, "successes": 0, "mean_steps": float("nan"),
                "failed_seeds": []}
    workers = (os.cpu_count() or 1) if workers is None else workers
    # Enough chunks to balance the workers, each at most one wave.
    size = max(1, min(wave, -(-len(seeds) // max(1, 2 * workers))))
    chunks = [seeds[i : i + size] for i in range(0, len(seeds), size)]
    bar = progress_meter(len(seeds), f"evaluating ({task}{', ' + label if label else ''})", "trial", progress)
    results: list[tuple[int, bool, int]] = []
    try:
        if workers == 0:
            if model is None:
                from memory.module import build_policy

                model = build_policy(spec)
                model.load_state_dict(state_dict)
            device = next(model.parameters()).device
            was_training = model.training
            kept = envs is not None
            envs = envs if kept else []
            while len(envs) < size:
                envs.append(make_task_env(task, **env_kwargs))
            try:
                for chunk in chunks:
                    results.extend(run_wave(model, envs[: len(chunk)], chunk, device=device, budget=budget))
                    if bar is not None:
                        bar.update(len(chunk))
            finally:
                model.train(was_training)
                if not kept:
                    close_envs(envs)
        else:
            state = {k: v.detach().cpu() for k, v in state_dict.items()}
            ctx = multiprocessing.get_context("spawn")
            with ctx.Pool(min(workers, len(chunks)), initializer=_init_worker,
                          initargs=(dict(spec), state, task, env_kwargs, budget)) as pool:
                for part in pool.imap_unordered(_run_chunk, chunks):
                    results.extend(part)
                    if bar is not None:
                        bar.update(len(part))
    finally:
        if bar is not None:
            bar.close()
    results.sort(key=lambda r: r[0])
    successes = sum(1 for _, ok, _ in results if ok)
    return {
        "success_rate": successes / len(results),
        "trials": len(results),
        "successes": successes,
        "mean_steps": float(np.mean([s for _, _, s in results])),
        "failed_seeds": [s for s, ok, _ in results if not ok][:20],
    }


__all__ = ["close_envs", "eval_seeds", "evaluate", "run_wave"]
