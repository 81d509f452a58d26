"""Evaluation rollouts: batched policy inference in this process, Meta-World stepping in worker processes.

Layout. Each task of a call gets ``envs_per_task`` concurrent episode slots; slot ``k`` of a task runs its
episodes ``k, k + K, k + 2K, ...`` back to back, and slots are dealt round-robin to the workers, each slot
owning one simulator (kept across calls by an :class:`EvalPool`). Slots form two groups (even and odd slot
ids), each spread over all workers, stepped alternately: while the workers step one group, this process runs
the policy once on the other group's live observations (stacked in slot order) and sends each worker its rows
of the actions. Which episodes are in a batch depends only on episode lengths, never on the number of
workers, and each episode starts from ``episode_seed(seed, task, episode, "eval")``; so results are the same
for any worker count (and, for a batch-invariant policy, any ``envs_per_task``).

An episode succeeds if ``info["success"]`` is true at any step within ``max_steps``; it stops at that step.
Actions are ``nan_to_num``-ed and clipped to [-1, 1] before stepping.

Examples:
    >>> with EvalPool(workers=2) as pool:  # doctest: +SKIP
    ...     success = pool.evaluate(policy, tasks=bench.tasks, task_ids=range(10), episodes=100, seed=0)
    >>> success.mean(axis=1)  # per-task success rate  # doctest: +SKIP
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing as mp
import os
import weakref
from collections.abc import Callable, Iterator, Sequence

import numpy as np
import torch
from tqdm.auto import tqdm

from envs.metaworld.benchmarks import canonical_task
from envs.metaworld.env import MAX_EPISODE_STEPS, episode_seed
from envs.metaworld.workers import eval_worker

Policy = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
"""``policy(obs [B, 39] float32, task_ids [B] int64) -> actions [B, 4]`` (CPU tensors in; any device out)."""

_TARGET_SLOTS = 32  # concurrent episodes per call when envs_per_task is not given (about 30 MB each)
_GROUPS = 2  # slot groups stepped alternately (slot id mod 2), so workers never wait for the policy


def shard_episodes(episodes: int, rank: int, world_size: int) -> range:
    """The episode indices of each task that DDP rank ``rank`` of ``world_size`` evaluates.

    Args:
        episodes: episodes per task.
        rank: this rank.
        world_size: number of ranks.

    Returns:
        ``range(rank, episodes, world_size)``; the ranks' ranges partition ``range(episodes)``.
    """
    if not 0 <= rank < world_size:
        raise ValueError(f"need 0 <= rank < world_size, got rank={rank}, world_size={world_size}")
    return range(rank, episodes, world_size)


def merge_shards(results: Sequence[np.ndarray]) -> np.ndarray:
    """Combine the per-rank arrays of :meth:`EvalPool.evaluate` (NaN where a rank did not run an episode).

    Args:
        results: one ``[tasks, episodes]`` array per rank (e.g. after ``all_gather``).

    Returns:
        The full ``[tasks, episodes]`` array.
    """
    merged = np.full_like(np.asarray(results[0], dtype=np.float64), np.nan)
    for r in results:
        r = np.asarray(r, dtype=np.float64)
        merged = np.where(np.isnan(r), merged, r)
    return merged


# Thread pools of the numeric libraries; a worker runs one simulator at a time, so one thread each.
_THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


@contextlib.contextmanager
def _one_thread_children() -> Iterator[None]:
    # A spawned child reads these when it loads numpy; setting them in the child itself comes too late.
    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    os.environ.update({k: "1" for k in _THREAD_VARS})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _shutdown(processes: list, conns: list) -> None:
    for conn in conns:
        try:
            conn.send(("close",))
        except (OSError, ValueError):
            pass
    for p in processes:
        p.join(timeout=5)
        if p.is_alive():
            p.terminate()
            p.join(timeout=5)
    for conn in conns:
        conn.close()


class EvalPool:
    """Worker processes that step Meta-World envs for repeated evaluations (start-up is paid once).

    Use as a context manager or call :meth:`close`; workers are also shut down when the pool is garbage
    collected or the interpreter exits. After an error during :meth:`evaluate` the pool is closed.

    Args:
        workers: worker processes; default every core.
        envs_per_task: concurrent episodes per task; default ``max(2, ceil(32 / len(tasks)))`` per call.
        start_method: multiprocessing start method (``"spawn"`` or ``"forkserver"``; simulators are built in
            the workers either way).
    """

    def __init__(
        self, *, workers: int | None = None, envs_per_task: int | None = None, start_method: str = "spawn"
    ) -> None:
        self.workers = max(1, workers or os.cpu_count() or 1)
        self.envs_per_task = envs_per_task
        ctx = mp.get_context(start_method)
        self._conns, self._processes = [], []
        with _one_thread_children():
            for i in range(self.workers):
                parent, child = ctx.Pipe()
                p = ctx.Process(target=eval_worker, args=(child,), daemon=True, name=f"metaworld-eval-{i}")
                p.start()
                child.close()
                self._conns.append(parent)
                self._processes.append(p)
        self._finalizer = weakref.finalize(self, _shutdown, self._processes, self._conns)

    def __enter__(self) -> EvalPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return not self._finalizer.alive

    def close(self) -> None:
        """Stop the workers (idempotent)."""
        self._finalizer()

    def _send(self, w: int, msg: tuple) -> None:
        try:
            self._conns[w].send(msg)
        except OSError as err:
            raise RuntimeError(f"evaluation worker {w} died (exit code {self._processes[w].exitcode})") from err

    def _recv(self, w: int) -> tuple:
        try:
            msg = self._conns[w].recv()
        except (EOFError, OSError) as err:
            raise RuntimeError(f"evaluation worker {w} died (exit code {self._processes[w].exitcode})") from err
        if msg[0] == "error":
            raise RuntimeError(f"evaluation worker {w} failed:\n{msg[1]}")
        return msg

    def evaluate(
        self,
        policy: Policy,
        *,
        tasks: Sequence[str],
        task_ids: Sequence[int],
        episodes: int,
        max_steps: int = MAX_EPISODE_STEPS,
        seed: int,
        shard: tuple[int, int] | None = None,
        progress: bool = False,
    ) -> np.ndarray:
        """Run ``episodes`` fresh-goal episodes of every task and report which succeeded.

        Args:
            policy: batched policy, called in this process under ``torch.inference_mode``.
            tasks: Meta-World task names (repeats allowed).
            task_ids: the id passed to the policy for each entry of ``tasks`` (its one-hot index).
            episodes: episodes per task.
            max_steps: horizon.
            seed: base seed; episode ``e`` of task ``t`` starts from ``episode_seed(seed, t, e, "eval")``.
            shard: ``(rank, world_size)``: run only the episodes :func:`shard_episodes` gives this rank.
            progress: show a tqdm bar over episodes.

        Returns:
            Float array ``[len(tasks), episodes]``: 1.0 success, 0.0 failure, NaN for episodes of other shards
            (combine ranks with :func:`merge_shards`). ``result.mean(axis=1)`` is the success rate per task.
        """
        if self.closed:
            raise RuntimeError("EvalPool is closed")
        tasks = [canonical_task(t) for t in tasks]
        if len(task_ids) != len(tasks):
            raise ValueError(f"{len(tasks)} tasks but {len(task_ids)} task ids")
        rank, world = shard if shard is not None else (0, 1)
        mine = list(shard_episodes(episodes, rank, world))
        result = np.full((len(tasks), episodes), np.nan)
        result[:, mine] = 0.0
        if not tasks or not mine:
            return result
        per_task = min(len(mine), self.envs_per_task or max(2, math.ceil(_TARGET_SLOTS / len(tasks))))
        slot_task, specs = [], [[] for _ in range(self.workers)]
        for p, task in enumerate(tasks):
            for k in range(per_task):
                jobs = [(e, episode_seed(seed, task, e, "eval")) for e in mine[k::per_task]]
                slot = len(slot_task)
                specs[(slot // _GROUPS) % self.workers].append((slot, task, jobs))  # each worker gets every group
                slot_task.append(p)
        slot_task_arr = np.asarray(slot_task)
        slot_ids = np.asarray(task_ids, dtype=np.int64)[slot_task_arr]
        active = [w for w in range(self.workers) if specs[w]]
        # live[g][w] = (slot ids, observations) of group g on worker w; pending[g] = workers stepping group g.
        live: list[dict[int, tuple[np.ndarray, np.ndarray]]] = [{} for _ in range(_GROUPS)]
        pending: list[list[int]] = [[] for _ in range(_GROUPS)]
        bar = tqdm(total=len(tasks) * len(mine), desc="evaluate", disable=not progress, leave=False)

        def dispatch(g: int) -> None:
            entries = [(w, v) for w, v in live[g].items() if len(v[0])]
            if not entries:
                return
            ids = np.concatenate([v[0] for _, v in entries])
            obs = np.concatenate([v[1] for _, v in entries])
            order = np.argsort(ids, kind="stable")
            with torch.inference_mode():
                out = policy(torch.from_numpy(obs[order]), torch.from_numpy(slot_ids[ids[order]]))
            out = torch.as_tensor(out).detach().to("cpu", torch.float32).numpy()
            if out.shape != (len(ids), 4):
                raise ValueError(f"policy returned shape {out.shape}, expected {(len(ids), 4)}")
            actions = np.empty_like(out)
            actions[order] = np.clip(np.nan_to_num(out, nan=0.0, posinf=1.0, neginf=-1.0), -1.0, 1.0)
            start = 0
            for w, (w_ids, _) in entries:
                self._send(w, ("step", w_ids, actions[start : start + len(w_ids)]))
                start += len(w_ids)
            pending[g] = [w for w, _ in entries]

        def absorb(w: int, msg: tuple) -> tuple[np.ndarray, np.ndarray]:
            _, ids, obs, finished = msg
            for slot, episode, success, _length in finished:
                result[slot_task_arr[slot], episode] = float(success)
            bar.update(len(finished))
            return ids, obs

        try:
            for w in active:
                self._send(w, ("start", specs[w], max_steps))
            for w in active:
                ids, obs = absorb(w, self._recv(w))
                for g in range(_GROUPS):
                    mask = ids % _GROUPS == g
                    live[g][w] = (ids[mask], obs[mask])
            # Two groups in flight: while the workers step one, this process runs the policy on the other, so
            # neither side waits for the other. A group's batch does not depend on the worker count.
            for g in range(_GROUPS):
                dispatch(g)
            while any(pending):
                for g in range(_GROUPS):
                    workers, pending[g] = pending[g], []
                    for w in workers:
                        live[g][w] = absorb(w, self._recv(w))
                    dispatch(g)
        except BaseException:
            self.close()  # a half-finished exchange leaves the pipes out of step
            raise
        finally:
            bar.close()
        return result


def evaluate(
    policy: Policy,
    *,
    tasks: Sequence[str],
    task_ids: Sequence[int],
    episodes: int,
    max_steps: int = MAX_EPISODE_STEPS,
    seed: int,
    workers: int | None = None,
    progress: bool = False,
    shard: tuple[int, int] | None = None,
) -> np.ndarray:
    """One-off evaluation with a temporary :class:`EvalPool`; see :meth:`EvalPool.evaluate`.

    Args:
        policy: batched policy ``policy(obs [B, 39], task_ids [B]) -> [B, 4]``.
        tasks: Meta-World task names.
        task_ids: policy task id per entry of ``tasks``.
        episodes: episodes per task.
        max_steps: horizon.
        seed: base seed.
        workers: worker processes; default every core (never more than there are episode slots).
        progress: show a tqdm bar.
        shard: ``(rank, world_size)`` to evaluate only this rank's episodes.

    Returns:
        Float array ``[len(tasks), episodes]`` of per-episode success (NaN outside the shard).
    """
    per_task = max(2, math.ceil(_TARGET_SLOTS / max(1, len(tasks))))
    slots = len(tasks) * min(per_task, max(1, episodes))
    with EvalPool(workers=min(workers or os.cpu_count() or 1, max(1, slots))) as pool:
        return pool.evaluate(
            policy, tasks=tasks, task_ids=task_ids, episodes=episodes, max_steps=max_steps, seed=seed,
            shard=shard, progress=progress,
        )
