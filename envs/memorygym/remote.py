"""A Memory Gym env in a worker process of its own, behind a gymnasium interface.

pygame keeps one display per process and Memory Gym's ``close()`` quits it for every env of the process, so each env
that rollouts use runs :class:`envs.memorygym.common.LocalMemoryGymEnv` in its own child process. The child is a
plain ``python -m envs.memorygym.worker`` started with :mod:`subprocess` (not :mod:`multiprocessing`: rollout
workers are daemonic pool processes, which may not have multiprocessing children), talking pickled requests over its
stdin and stdout. It exits when it is told to, or when its parent goes away (end of file on stdin), so a killed run
leaves no env processes behind.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import subprocess
import sys
from pathlib import Path
from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces

from envs.memorygym.common import (
    NUM_ACTIONS,
    frame_shape,
    max_episode_steps,
    resolve_settings,
)

_ROOT = str(Path(__file__).resolve().parents[2])  # the folder holding the envs package


class RemoteMemoryGymEnv(gymnasium.Env):
    """A Memory Gym task with the thesis' settings, stepped in a child process (see the module docstring).

    Same observations, actions, settings and ``info`` as :class:`envs.memorygym.common.LocalMemoryGymEnv`.

    Args:
        task: ``"mortar-mayhem"``, ``"mystery-path"`` or ``"searing-spotlights"``.
        **settings: Memory Gym reset parameters overriding the thesis' settings.

    Raises:
        ValueError, TypeError: an unknown task or setting (checked here, before the child starts).
        RuntimeError: the child could not build the env (its error message is passed on).
    """

    metadata: ClassVar[dict] = {"render_modes": []}

    def __init__(self, task: str, **settings: Any) -> None:
        self.task = task
        self.settings = resolve_settings(task, settings)  # validates task and names before starting a process
        self.max_steps = max_episode_steps(task, self.settings)
        self.observation_space = spaces.Box(0, 255, frame_shape(self.settings), np.uint8)
        self.action_space = spaces.Discrete(NUM_ACTIONS[task])
        env = dict(os.environ)
        env.update(SDL_AUDIODRIVER="dummy", SDL_VIDEODRIVER="dummy", PYGAME_HIDE_SUPPORT_PROMPT="1",
                   OMP_NUM_THREADS="1")
        env["PYTHONPATH"] = os.pathsep.join(p for p in (_ROOT, env.get("PYTHONPATH", "")) if p)
        self._proc: subprocess.Popen | None = subprocess.Popen(
            [sys.executable, "-m", "envs.memorygym.worker"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            env=env, cwd=_ROOT,
        )
        # The answer to "init" is read on first use, so that a wave of envs starts its processes side by side.
        self._pending = ["init"]
        self._send("init", task, self.settings)

    def _send(self, command: str, *args: Any) -> None:
        if self._proc is None:
            raise RuntimeError(f"the {self.task} env is closed")
        try:
            pickle.dump((command, args), self._proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
            self._proc.stdin.flush()
        except BrokenPipeError as err:
            raise RuntimeError(f"the {self.task} env process died (exit code {self._proc.poll()}) "
                               f"before {command!r}") from err

    def _receive(self, command: str) -> Any:
        try:
            ok, value = pickle.load(self._proc.stdout)
        except EOFError as err:
            raise RuntimeError(f"the {self.task} env process died (exit code {self._proc.poll()}) "
                               f"during {command!r}") from err
        if not ok:
            raise RuntimeError(f"the {self.task} env process failed during {command!r}: {value}")
        return value

    def _call(self, command: str, *args: Any) -> Any:
        while self._pending:
            self._receive(self._pending.pop(0))
        self._send(command, *args)
        return self._receive(command)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Start an episode (see :meth:`LocalMemoryGymEnv.reset`)."""
        if options:
            raise ValueError(f"{type(self).__name__}.reset takes no options (settings are fixed at construction), "
                             f"got {sorted(options)}")
        super().reset(seed=seed)
        return self._call("reset", seed)

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Advance one step (see :meth:`LocalMemoryGymEnv.step`)."""
        self.step_async(action)
        return self.step_wait()

    # Split calls, as gymnasium's AsyncVectorEnv has them: a caller with many envs sends every request first and
    # then collects the answers, so that the env processes step side by side instead of one after another.
    def reset_async(self, *, seed: int | None = None) -> None:
        """Send a reset (answered by :meth:`reset_wait`)."""
        super().reset(seed=seed)
        self._request("reset", seed)

    def reset_wait(self) -> tuple[np.ndarray, dict]:
        """The answer to :meth:`reset_async`."""
        return self._answer("reset")

    def step_async(self, action: int) -> None:
        """Send a step (answered by :meth:`step_wait`)."""
        a = int(action)
        if not 0 <= a < self.action_space.n:
            raise ValueError(f"{self.task} action {action!r} not in [0, {self.action_space.n})")
        self._request("step", a)

    def step_wait(self) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """The answer to :meth:`step_async`."""
        return self._answer("step")

    def _request(self, command: str, *args: Any) -> None:
        while self._pending:
            self._receive(self._pending.pop(0))
        self._send(command, *args)
        self._pending = [command]

    def _answer(self, command: str) -> Any:
        if self._pending != [command]:
            raise RuntimeError(f"{command}_wait without a {command}_async before it (pending: {self._pending})")
        self._pending = []
        return self._receive(command)

    @property
    def pid(self) -> int | None:
        """The child process' id (None once closed)."""
        return None if self._proc is None else self._proc.pid

    def close(self) -> None:
        """Close the env and end its process."""
        proc, self._proc = self._proc, None
        if proc is None:
            return
        try:
            pickle.dump(("close", ()), proc.stdin)
            proc.stdin.close()
            proc.wait(timeout=10)
        except Exception:  # noqa: BLE001 - it is going away either way
            proc.kill()
            proc.wait()
        finally:
            if proc.stdout is not None:
                proc.stdout.close()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):  # interpreter shutdown: nothing useful to report
            self.close()
