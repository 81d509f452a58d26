"""Memory Gym tasks with the thesis' settings, as gymnasium envs that live in the current process.

Memory Gym (Pleines et al., ``memory-gym`` 1.0.2 on PyPI) draws every frame with pygame onto the one display surface
pygame keeps per process and reads it back with ``pygame.surfarray``; ``close()`` calls ``pygame.quit()``, which tears
that display down for every env of the process. So :class:`LocalMemoryGymEnv` allows one live env per process and is
what the experts run (they read the env's internal state); rollouts get their envs from
:func:`envs.memorygym.make_env`, each in a worker process of its own (:mod:`envs.memorygym.remote`).

What this wrapper changes, and nothing else:

* **Orientation.** ``pygame.surfarray.array3d`` returns ``[x, y, rgb]``, the transpose of an image. Frames here are
  ``[row, column, rgb]`` = ``[y, x, rgb]`` (84x84x3 uint8), so row 0 is the top of the screen (in Searing Spotlights
  the health/last-action bar), as :func:`matplotlib.pyplot.imshow` and the Nature CNN expect.
* **Actions.** Mortar Mayhem Grid and Mystery Path Grid keep their ``Discrete(4)``: 0 nop, 1 turn left, 2 turn right,
  3 forward. Searing Spotlights' ``MultiDiscrete([3, 3])`` (horizontal: none/left/right, vertical: none/up/down) is
  flattened to ``Discrete(9)``, action ``a`` being ``[a // 3, a % 3]`` (the reference AttentionTuner code's order).
* **Settings.** The thesis' settings (appendix "Environment Settings") are the reset parameters every episode uses;
  keyword arguments override Memory Gym's reset parameters by their own names (checked against the task's
  ``default_reset_parameters``), e.g. ``make_env("mortar-mayhem", command_count=[5])``.
* **Frame size.** ``frame_size`` (not a Memory Gym parameter; default 84, the thesis' size) may be 42: each frame is
  then the mean of its 2x2 pixel blocks, ``[42, 42, 3]`` uint8 (a CPU-sized preset's option: the Nature CNN needs
  about a tenth of the multiply-adds on it, counted, not timed; commands, tiles, the agent and the path stay
  legible). Memory Gym still draws at 84.
* **info.** ``info["success"]`` is a bool on the last step (Memory Gym gives 0/1 there and nothing before).
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass, field
from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces

TASKS: tuple[str, ...] = ("mortar-mayhem", "mystery-path", "searing-spotlights")
# The Memory Gym envs the thesis used (``MortarMayhem-Grid-v0``, ``MysteryPath-Grid-v0``, ``SearingSpotlights-v0``).
ENV_CLASSES: dict[str, str] = {
    "mortar-mayhem": "memory_gym.mortar_mayhem_grid:GridMortarMayhemEnv",
    "mystery-path": "memory_gym.mystery_path_grid:GridMysteryPathEnv",
    "searing-spotlights": "memory_gym.searing_spotlights:SearingSpotlightsEnv",
}
# Thesis appendix "Environment Settings": Mortar Mayhem Grid with 10 commands; Mystery Path Grid with origin and goal
# hidden; Searing Spotlights with the agent visible for the first 6 steps (the lights dim off over 6 steps and the
# agent is drawn under them) and a single coin unlocking the exit. Everything else at Memory Gym's defaults (which
# these values also are in memory-gym 1.0.2; they are spelled out so a changed default cannot change the task).
THESIS_SETTINGS: dict[str, dict[str, Any]] = {
    "mortar-mayhem": {"command_count": [10]},
    "mystery-path": {"show_origin": False, "show_goal": False},
    "searing-spotlights": {"light_dim_off_duration": 6, "agent_visible": False, "num_coins": [1], "use_exit": True},
}
NUM_ACTIONS: dict[str, int] = {"mortar-mayhem": 4, "mystery-path": 4, "searing-spotlights": 9}
FRAME_SHAPE: tuple[int, int, int] = (84, 84, 3)
# The wrapper's own setting (see the module docstring) and the sizes it takes: 84 divided by an integer, down to the
# smallest frame the Nature CNN's three convolutions still map to one cell (36 pixels).
FRAME_SIZES: tuple[int, ...] = (84, 42)

# Grid tasks (Memory Gym's GridCharacterController): 0 nop, 1 rotate left (+90 degrees), 2 rotate right, 3 forward.
NOOP, LEFT, RIGHT, FORWARD = 0, 1, 2, 3

_LIVE: list[int] = []  # ids of the LocalMemoryGymEnv alive in this process (at most one)


def _check_task(task: str) -> None:
    if task not in ENV_CLASSES:
        raise ValueError(f"unknown Memory Gym task {task!r}; expected one of {TASKS}")


def _env_class(task: str) -> type:
    import importlib

    module, _, name = ENV_CLASSES[task].partition(":")
    try:
        return getattr(importlib.import_module(module), name)
    except ModuleNotFoundError as err:
        if (err.name or "").split(".")[0] != "memory_gym":
            raise
        raise ModuleNotFoundError(
            f"Memory Gym task {task!r} needs the memory-gym package: pip install --no-deps memory-gym==1.0.2 "
            "(without its pinned gymnasium 0.29 and pygame; it runs on gymnasium 1.4 with pygame-ce)",
            name="memory_gym",
        ) from None


def default_settings(task: str) -> dict[str, Any]:
    """Memory Gym's own reset parameters of a task (the names :func:`resolve_settings` accepts).

    Args:
        task: one of ``TASKS``.

    Returns:
        A copy of the env class' ``default_reset_parameters``.
    """
    _check_task(task)
    return dict(_env_class(task).default_reset_parameters)


def resolve_settings(task: str, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The thesis' settings of a task with ``overrides`` on top, validated against Memory Gym's parameter names.

    Args:
        task: one of ``TASKS``.
        overrides: Memory Gym reset parameters, e.g. ``{"command_count": [5]}``.

    Returns:
        The settings passed as ``options`` to every ``reset`` (only the thesis' keys and the overrides; Memory Gym
        fills in the rest from its defaults).

    Raises:
        ValueError: an unknown task.
        TypeError: an unknown setting (the message lists the accepted ones).
    """
    accepted = default_settings(task)
    overrides = dict(overrides or {})
    unknown = sorted(set(overrides) - set(accepted) - {"frame_size"})
    if unknown:
        raise TypeError(f"Memory Gym task {task!r} got unknown setting(s) {unknown}; accepted: "
                        f"{sorted(accepted)} and frame_size")
    if "frame_size" in overrides:
        size = overrides["frame_size"]
        if isinstance(size, bool) or not isinstance(size, int) or size not in FRAME_SIZES:
            raise ValueError(f"frame_size must be one of {FRAME_SIZES}, got {size!r}")
        if size == FRAME_SHAPE[0]:
            del overrides["frame_size"]  # the default: the same settings (and dataset cache key) as leaving it out
    return {**THESIS_SETTINGS[task], **overrides}


def frame_shape(settings: dict[str, Any]) -> tuple[int, int, int]:
    """The ``[rows, columns, 3]`` shape of the frames an env of these (resolved) settings returns."""
    size = int(settings.get("frame_size", FRAME_SHAPE[0]))
    return (size, size, 3)


def shrink(frame: np.ndarray, size: int) -> np.ndarray:
    """An ``[84, 84, 3]`` uint8 frame as ``[size, size, 3]``: the rounded mean of each block (84 / size pixels square)."""
    if size == frame.shape[0]:
        return frame
    k = frame.shape[0] // size
    wide = frame.astype(np.uint16)
    blocks = sum(wide[i::k, j::k] for i in range(k) for j in range(k))  # strided adds: 5x faster than reshape-sum
    return ((blocks + (k * k) // 2) // (k * k)).astype(np.uint8)


def max_episode_steps(task: str, settings: dict[str, Any]) -> int:
    """The most steps an episode of these settings can last (Memory Gym's own limit).

    Mortar Mayhem has no step limit of its own; its episodes end with the last command's check, so its bound is
    Memory Gym's ``calc_max_episode_steps`` of the settings (119 for the thesis' 10 commands; the episodes take 118).
    """
    params = {**default_settings(task), **settings}
    if task == "mortar-mayhem":
        from memory_gym.pygame_assets import calc_max_episode_steps

        return int(calc_max_episode_steps(max(params["command_count"]), max(params["command_show_duration"]),
                                          max(params["command_show_delay"]), max(params["explosion_delay"]),
                                          max(params["explosion_duration"])))
    return int(params["max_steps"])


def to_image(surface_array: np.ndarray) -> np.ndarray:
    """``pygame.surfarray`` ``[x, y, 3]`` -> image ``[y, x, 3]`` (row 0 at the top), contiguous uint8."""
    return np.ascontiguousarray(np.asarray(surface_array, dtype=np.uint8).transpose(1, 0, 2))


def flat_to_multi(action: int) -> list[int]:
    """Searing Spotlights: flat action ``a`` in ``[0, 9)`` -> ``[horizontal, vertical] = [a // 3, a % 3]``."""
    a = int(action)
    if not 0 <= a < 9:
        raise ValueError(f"Searing Spotlights action {action!r} not in [0, 9)")
    return [a // 3, a % 3]


class LocalMemoryGymEnv(gymnasium.Env):
    """One Memory Gym task, in this process, with the thesis' settings, image-oriented frames and flat actions.

    Only one may be alive per process (pygame's one display; ``close`` quits pygame). ``raw`` is the Memory Gym env,
    whose internal state the experts read.

    Args:
        task: ``"mortar-mayhem"``, ``"mystery-path"`` or ``"searing-spotlights"``.
        **settings: Memory Gym reset parameters overriding the thesis' settings (see :func:`resolve_settings`).

    Examples:
        >>> env = LocalMemoryGymEnv("searing-spotlights")  # doctest: +SKIP
        >>> obs, info = env.reset(seed=0)  # doctest: +SKIP
        >>> obs.shape, env.action_space  # doctest: +SKIP
        ((84, 84, 3), Discrete(9))
    """

    metadata: ClassVar[dict] = {"render_modes": []}

    def __init__(self, task: str, **settings: Any) -> None:
        _check_task(task)
        self.task = task
        self.settings = resolve_settings(task, settings)
        if _LIVE:
            raise RuntimeError(
                "a Memory Gym env is already alive in this process (pygame keeps one display per process and close() "
                "quits it for every env); close it first, or use envs.memorygym.make_env, which runs each env in a "
                "worker process of its own"
            )
        os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        self.raw = _env_class(task)(render_mode=None)
        _LIVE.append(id(self))
        self._closed = False
        self.max_steps = max_episode_steps(task, self.settings)
        self.observation_space = spaces.Box(0, 255, frame_shape(self.settings), np.uint8)
        self.action_space = spaces.Discrete(NUM_ACTIONS[task])

    def _frame(self, obs: np.ndarray) -> np.ndarray:
        return shrink(to_image(obs), self.observation_space.shape[0])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Start an episode with the env's settings; the same seed gives the same episode.

        Args:
            seed: seeds Memory Gym's ``np_random``.
            options: must be empty: settings are fixed at construction (they are part of a dataset's cache key).

        Returns:
            The first frame ``[84, 84, 3]`` uint8 (``frame_size`` square) and an empty info dict.
        """
        if options:
            raise ValueError(f"{type(self).__name__}.reset takes no options (settings are fixed at construction), "
                             f"got {sorted(options)}")
        super().reset(seed=seed)
        options = {k: v for k, v in self.settings.items() if k != "frame_size"}
        obs, _ = self.raw.reset(seed=seed, options=options)
        return self._frame(obs), {}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Advance one step.

        Args:
            action: an int in ``[0, action_space.n)``.

        Returns:
            ``(frame, reward, terminated, truncated, info)``; Memory Gym reports its own step limit as done, so
            ``truncated`` is always False; ``info["success"]`` (bool) is set on the last step.
        """
        a = int(action)
        if not 0 <= a < self.action_space.n:
            raise ValueError(f"{self.task} action {action!r} not in [0, {self.action_space.n})")
        obs, reward, done, truncated, info = self.raw.step(flat_to_multi(a) if self.task == "searing-spotlights" else a)
        info = dict(info)
        if done or truncated:
            info["success"] = bool(info.get("success", 0))
        return self._frame(obs), float(reward), bool(done), bool(truncated), info

    def close(self) -> None:
        """Close the env and quit pygame (this process' display)."""
        if self._closed:
            return
        self._closed = True
        try:
            self.raw.close()
        finally:
            if id(self) in _LIVE:
                _LIVE.remove(id(self))

    def __del__(self) -> None:
        with contextlib.suppress(Exception):  # interpreter shutdown: nothing useful to report
            if not getattr(self, "_closed", True):
                self.close()


@dataclass
class Episode:
    """One expert demonstration with its memory dependency pairs (the record ``memory.data`` producers return).

    The same fields as :class:`envs.ltmb.common.Episode`, defined here so that env worker processes need not import
    Minigrid.

    Attributes:
        observations: uint8 ``[T, 84, 84, 3]``; ``observations[t]`` is the frame the agent had before action ``t``.
        actions: int64 ``[T]``.
        pairs: int64 ``[K, 2]``, rows ``(p, q)`` with ``0 <= p <= q < T``: observation ``p`` is recalled at ``q``.
        success: whether the episode ended in the task's success.
        env_kwargs: the resolved settings (``make_env(task, **env_kwargs)`` rebuilds the env).
        seed: the env seed the episode was drawn from (``memory.data`` records it).
    """

    observations: np.ndarray
    actions: np.ndarray
    pairs: np.ndarray
    success: bool
    env_kwargs: dict = field(default_factory=dict)
    seed: int | None = None

    def __len__(self) -> int:
        return int(self.actions.shape[0])


__all__ = [
    "ENV_CLASSES",
    "FORWARD",
    "FRAME_SHAPE",
    "FRAME_SIZES",
    "LEFT",
    "NOOP",
    "NUM_ACTIONS",
    "RIGHT",
    "TASKS",
    "THESIS_SETTINGS",
    "Episode",
    "LocalMemoryGymEnv",
    "default_settings",
    "flat_to_multi",
    "frame_shape",
    "max_episode_steps",
    "resolve_settings",
    "shrink",
    "to_image",
]
