"""Code that runs inside worker processes: scripted-expert attempts and the evaluation stepping loop.

Only numpy and Meta-World are imported here (no torch), so a spawned worker starts quickly; simulators are
built inside the worker and cached there.
"""

from __future__ import annotations

import os
import traceback
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from envs.metaworld.env import MetaWorldEnv, episode_seed, quiet_metaworld_warnings

_DEMO_ENVS: dict[str, MetaWorldEnv] = {}


def _init_worker() -> None:
    # One simulator per process: keep any BLAS/OpenMP pools in workers at one thread.
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    quiet_metaworld_warnings()


def scripted_policy(task: str) -> Any:
    """Meta-World's hand-designed expert for ``task`` (``policy.get_action(obs) -> action``, unclipped)."""
    from metaworld.policies import ENV_POLICY_MAP

    return ENV_POLICY_MAP[task]()


def demo_attempts(task: str, seed: int, attempts: list[int], max_steps: int) -> list[tuple]:
    """Roll the scripted expert for the given attempt indices, each from its own episode seed.

    A rollout stops at the first step whose ``info["success"]`` is true; it is failed if none is within
    ``max_steps``.

    Args:
        task: Meta-World task name.
        seed: base seed; attempt ``k`` uses ``episode_seed(seed, task, k, "demo")``.
        attempts: attempt indices to run.
        max_steps: horizon.

    Returns:
        ``(k, success, observations [L, 39] float32, raw actions [L, 4] float32)`` per attempt; arrays are
        ``None`` for failed attempts.
    """
    _init_worker()
    env = _DEMO_ENVS.get(task)
    if env is None or env.max_episode_steps != max_steps:
        env = _DEMO_ENVS[task] = MetaWorldEnv(task=task, max_episode_steps=max_steps)
    policy = scripted_policy(task)
    out = []
    for k in attempts:
        obs, _ = env.reset(seed=episode_seed(seed, task, k, "demo"))
        observations, actions, success = [], [], False
        for _ in range(max_steps):
            action = np.asarray(policy.get_action(obs), dtype=np.float32)
            observations.append(obs)
            actions.append(action)
            obs, _, _, _, info = env.step(action)
            if info["success"]:
                success = True
                break
        if success:
            out.append((k, True, np.stack(observations), np.stack(actions)))
        else:
            out.append((k, False, None, None))
    return out


class _Slot:
    """One concurrently running evaluation episode: an env and its queue of (episode, seed) jobs."""

    def __init__(self, env: MetaWorldEnv, jobs: list[tuple[int, int]]) -> None:
        self.env, self.jobs = env, list(jobs)
        self.episode, self.t, self.obs = -1, 0, None

    def start_next(self) -> bool:
        if not self.jobs:
            return False
        self.episode, ep_seed = self.jobs.pop(0)
        self.obs, _ = self.env.reset(seed=ep_seed)
        self.t = 0
        return True


def eval_worker(conn: Connection) -> None:
    """Serve evaluation requests over ``conn`` until ``("close",)`` or the pipe closes.

    Requests and replies:
        ``("start", slots, max_steps)`` with ``slots = [(slot_id, task, [(episode, seed), ...]), ...]``
        -> ``("obs", ids, obs, finished)``;
        ``("step", ids, actions)`` -> ``("obs", ids, obs, finished)``: the slots named in the request are
        stepped; the reply's ``ids`` are those of them (all slots, after ``start``) still live, in request
        order, ``obs`` their observations [n, 39] and ``finished`` a list of
        ``(slot_id, episode, success, length)``. A slot whose episode ends starts its next job at once.
        Errors come back as ``("error", traceback_text)``.
    """
    _init_worker()
    envs: dict[tuple[str, int], MetaWorldEnv] = {}
    slots: dict[int, _Slot] = {}
    max_steps = 0

    def reply(finished: list, ids: list[int]) -> None:
        ids = [i for i in ids if i in slots]
        obs = np.stack([slots[i].obs for i in ids]) if ids else np.zeros((0, 39), np.float32)
        conn.send(("obs", np.asarray(ids, dtype=np.int64), obs, finished))

    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        try:
            if msg[0] == "close":
                return
            if msg[0] == "start":
                _, spec, max_steps = msg
                # Env j of a task serves this worker's j-th slot of that task: stable across calls with the
                # same layout, so an EvalPool reuses its simulators; envs no slot needs now are freed.
                counts: dict[str, int] = {}
                keys = []
                for _, task, _ in spec:
                    keys.append((task, counts.get(task, 0)))
                    counts[task] = keys[-1][1] + 1
                for key in [key for key in envs if key not in keys or envs[key].max_episode_steps != max_steps]:
                    envs.pop(key).close()
                slots = {}
                for (slot_id, task, jobs), key in zip(spec, keys):
                    if key not in envs:
                        envs[key] = MetaWorldEnv(task=task, max_episode_steps=max_steps)
                    slot = _Slot(envs[key], jobs)
                    if slot.start_next():
                        slots[slot_id] = slot
                reply([], sorted(slots))
            elif msg[0] == "step":
                _, ids, actions = msg
                finished = []
                for slot_id, action in zip(ids.tolist(), actions):
                    slot = slots[slot_id]
                    slot.obs, _, _, _, info = slot.env.step(action)
                    slot.t += 1
                    if info["success"] or slot.t >= max_steps:
                        finished.append((slot_id, slot.episode, bool(info["success"]), slot.t))
                        if not slot.start_next():
                            del slots[slot_id]
                reply(finished, ids.tolist())
            else:
                raise ValueError(f"unknown request {msg[0]!r}")
        except (BrokenPipeError, ConnectionResetError):
            return  # the pool's process is gone (killed mid-evaluation): no one to reply to
        except Exception:
            try:
                conn.send(("error", traceback.format_exc()))
            except (BrokenPipeError, ConnectionResetError):
                return
