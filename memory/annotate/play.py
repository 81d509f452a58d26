"""Play mode: a person drives the dataset's task with the keyboard, and the episode becomes a new demonstration.

The environment is the dataset's own (:func:`memory.data.tasks.make_task_env` with the manifest's task and settings),
so a recorded demonstration has the same observations and actions as the generated ones. The page shows the agent's
observation, drawn as the filmstrip draws it: the person sees what the agent sees. Collection time runs from the
reset to the last step, and is saved with the demonstration. Only finished, successful episodes are saved, without
pairs (annotate them afterwards); they get env seeds from :data:`PLAY_SEED_BASE` on, disjoint from the generated
(``seed * SEED_STRIDE + i``) and evaluation (:data:`memory.data.format.EVAL_SEED_BASE` ...) ranges.
"""

from __future__ import annotations

import secrets
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from memory.annotate.store import AnnotationStore, Conflict, NotFound, RequestError
from memory.data.tasks import TASKS, make_task_env

PLAY_SEED_BASE = 3 * 10**12
MAX_SESSIONS = 4


@dataclass
class PlaySession:
    """One episode being played."""

    env: Any
    seed: int
    observation: np.ndarray
    started: float
    observations: list[np.ndarray] = field(default_factory=list)
    actions: list[int] = field(default_factory=list)
    done: bool = False
    success: bool = False
    finished: float | None = None
    saved_as: int | None = None

    @property
    def seconds(self) -> float:
        return (self.finished if self.finished is not None else time.monotonic()) - self.started


class PlayMode:
    """The play sessions of one server, on the dataset of ``store``.

    Args:
        store: the dataset the demonstrations are appended to.
    """

    def __init__(self, store: AnnotationStore) -> None:
        self.store = store
        self.sessions: dict[str, PlaySession] = {}
        self._lock = threading.Lock()

    def available(self) -> str | None:
        """None when the task can be played here, else why not."""
        task = self.store.ds.task
        if task not in TASKS:
            return f"task {task!r} has no registered environment (registered: {', '.join(TASKS)})"
        return None

    def start(self, seed: int | None = None) -> tuple[str, PlaySession]:
        """Reset a fresh environment; returns the session id and the session."""
        why = self.available()
        if why is not None:
            raise RequestError(f"play mode is not available: {why}")
        if seed is None:
            seed = PLAY_SEED_BASE + secrets.randbelow(10**9)
        elif isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
            raise RequestError(f"seed must be an integer in [0, 2^63), the dataset's seed range, got {seed!r}")
        try:
            env = make_task_env(self.store.ds.task, **self.store.ds.env_kwargs)
        except (ImportError, TypeError, ValueError) as err:  # e.g. the task's simulator package is not installed
            raise RequestError(f"play mode cannot build the {self.store.ds.task!r} environment: {err}") from None
        obs, _ = env.reset(seed=int(seed))
        obs = np.asarray(obs)
        if tuple(obs.shape) != tuple(self.store.ds.obs_shape):
            env.close()
            raise RequestError(
                f"the environment's observations have shape {list(obs.shape)}, "
                f"the dataset's {list(self.store.ds.obs_shape)}"
            )
        session = PlaySession(env=env, seed=int(seed), observation=obs, started=time.monotonic())
        sid = secrets.token_hex(8)
        with self._lock:
            while len(self.sessions) >= MAX_SESSIONS:
                old = next(iter(self.sessions))
                self.sessions.pop(old).env.close()
            self.sessions[sid] = session
        return sid, session

    def get(self, sid: str) -> PlaySession:
        """The session ``sid``.

        Raises:
            NotFound: no such session (finished, replaced, or never started).
        """
        session = self.sessions.get(sid)
        if session is None:
            raise NotFound(f"no play session {sid!r} (it ended or was replaced; start a new episode)")
        return session

    def step(self, sid: str, action: Any) -> PlaySession:
        """Take ``action`` in session ``sid``."""
        session = self.get(sid)
        n = self.store.ds.num_actions
        if isinstance(action, bool) or not isinstance(action, int) or not 0 <= action < n:
            raise RequestError(f"action must be an integer in [0, {n}), got {action!r}")
        if session.done:
            raise Conflict("the episode is over: save it or start a new one")
        session.observations.append(session.observation)
        session.actions.append(int(action))
        obs, _, terminated, truncated, info = session.env.step(int(action))
        session.observation = np.asarray(obs)
        if terminated or truncated:
            session.done = True
            session.success = bool(info.get("success", False))
            session.finished = time.monotonic()
        return session

    def save(self, sid: str) -> int:
        """Append the finished, successful episode of ``sid`` to the dataset; returns its demonstration index."""
        session = self.get(sid)
        if session.saved_as is not None:
            return session.saved_as
        if not session.done:
            raise Conflict("the episode is not over yet: only finished episodes are saved")
        if not session.success:
            raise Conflict("the episode failed: only successful demonstrations are saved; start a new one")
        obs = np.stack(session.observations).astype(np.dtype(self.store.ds.manifest["obs_dtype"]), copy=False)
        session.saved_as = self.store.append_demonstration(
            obs, np.asarray(session.actions, np.int64), seed=session.seed, success=True,
            collection_seconds=session.seconds,
        )
        return session.saved_as

    def close(self) -> None:
        """Close every environment."""
        with self._lock:
            for session in self.sessions.values():
                session.env.close()
            self.sessions.clear()
