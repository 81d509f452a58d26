"""Long-term Memory Benchmark (LTMB) on Minigrid: Hallway, Ordering, Counting, with experts and annotators.

Importing this package registers ``LTMB/Hallway-v0``, ``LTMB/Ordering-v0`` and ``LTMB/Counting-v0`` with gymnasium
(the thesis' settings are the defaults). ``gymnasium.make(id)`` gives the plain Minigrid environment, whose
observation is the dict ``{"image", "direction", "mission"}``; ``make_env(task)`` gives the same environment wrapped
so that the observation is just the uint8 [7, 7, 3] view, which is all the LTMB models read.

Actions are Minigrid's Discrete(7): 0 left, 1 right, 2 forward, 3 pickup, 4 drop, 5 toggle, 6 done. In all three
tasks pickup, drop and done do nothing. Hallway and Counting use left/right (turn), forward and toggle (open a door);
in Ordering the agent never moves: left (0) picks the left object of a query, right (1) the right one, and every
other action during a query is a wrong answer (during the first 18 steps, while objects are shown, any action does).

Examples:
    >>> from envs.ltmb import expert_episode, make_env
    >>> episode = expert_episode("hallway", seed=0)
    >>> episode.success, episode.observations.shape[1:]
    (True, (7, 7, 3))
    >>> env = make_env("counting", length=5)
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape
    (7, 7, 3)
"""

from __future__ import annotations

import inspect
from typing import Any

import gymnasium
import numpy as np
from minigrid.minigrid_env import MiniGridEnv
from minigrid.wrappers import ImgObsWrapper

from envs.ltmb.common import OBJECTS, Episode, render_observation
from envs.ltmb.counting import CountingEnv
from envs.ltmb.experts import CountingExpert, HallwayExpert, OrderingExpert
from envs.ltmb.hallway import HallwayEnv
from envs.ltmb.ordering import OrderingEnv

TASKS: tuple[str, ...] = ("hallway", "ordering", "counting")
ENV_CLASSES: dict[str, type[MiniGridEnv]] = {"hallway": HallwayEnv, "ordering": OrderingEnv, "counting": CountingEnv}
EXPERTS = {"hallway": HallwayExpert, "ordering": OrderingExpert, "counting": CountingExpert}
ENV_IDS: dict[str, str] = {task: f"LTMB/{task.capitalize()}-v0" for task in TASKS}
# The thesis' settings (appendix "Environment Settings"), registered as kwargs presets of the one class per task.
THESIS_SETTINGS: dict[str, dict[str, Any]] = {
    "hallway": {"length": 30},
    "ordering": {"length": 50},
    "counting": {"length": 20, "test_room_prob": 0.3, "empty_tile_prob": 0.1},
}


def _register() -> None:
    for task, cls in ENV_CLASSES.items():
        if ENV_IDS[task] not in gymnasium.registry:
            gymnasium.register(
                id=ENV_IDS[task], entry_point=f"{cls.__module__}:{cls.__name__}", kwargs=THESIS_SETTINGS[task]
            )


def _check_task(task: str) -> None:
    if task not in ENV_CLASSES:
        raise ValueError(f"unknown LTMB task {task!r}; expected one of {TASKS}")


def env_kwarg_names(task: str) -> tuple[str, ...]:
    """The keyword arguments ``make_env(task, ...)`` accepts.

    Args:
        task: one of ``TASKS``.

    Returns:
        The constructor's keyword names, e.g. ``("length", "max_steps", "render_mode", "tile_size")`` for Hallway.
    """
    _check_task(task)
    return tuple(inspect.signature(ENV_CLASSES[task].__init__).parameters)[1:]


def make_env(task: str, **kwargs: Any) -> gymnasium.Env:
    """Build one LTMB environment whose observation is the uint8 [7, 7, 3] Minigrid view.

    Args:
        task: "hallway", "ordering" or "counting".
        **kwargs: the task's settings (see ``env_kwarg_names``): ``length`` and ``max_steps`` for all, plus
            ``test_room_prob`` and ``empty_tile_prob`` for Counting, and ``render_mode``/``tile_size`` for
            rendering.

    Returns:
        The environment inside ``minigrid.wrappers.ImgObsWrapper`` (``env.unwrapped`` is the Minigrid env, with
        ``settings`` holding its resolved settings).

    Raises:
        ValueError: for an unknown task (the message lists ``TASKS``).
        TypeError: for an unknown keyword (the message lists the accepted ones).
    """
    accepted = env_kwarg_names(task)
    unknown = sorted(set(kwargs) - set(accepted))
    if unknown:
        raise TypeError(f"make_env({task!r}) got unknown keyword(s) {unknown}; accepted: {list(accepted)}")
    return ImgObsWrapper(ENV_CLASSES[task](**kwargs))


def make_expert(task: str) -> HallwayExpert | OrderingExpert | CountingExpert:
    """A fresh programmed expert for a task (``act(image) -> action``, ``pairs_array()``).

    Args:
        task: one of ``TASKS``.

    Returns:
        The task's expert, ready for a new episode.
    """
    _check_task(task)
    return EXPERTS[task]()


def expert_episode(task: str, *, seed: int, env_kwargs: dict | None = None) -> Episode:
    """Roll out the programmed expert for one seeded episode and annotate its memory dependency pairs.

    Args:
        task: "hallway", "ordering" or "counting".
        seed: passed to ``reset(seed=...)``; the same seed gives the same episode.
        env_kwargs: settings for ``make_env`` (thesis defaults where left out); ``render_mode`` is not needed.

    Returns:
        The ``Episode``: observations [T, 7, 7, 3] (o_t seen before action t), actions [T], pairs [K, 2] with
        0 <= p <= q < T, whether it succeeded, and the resolved settings.

    Examples:
        >>> episode = expert_episode("ordering", seed=3, env_kwargs={"length": 5})
        >>> len(episode), episode.pairs.shape
        (23, (10, 2))
    """
    env = make_env(task, **(env_kwargs or {}))
    expert = make_expert(task)
    obs, _ = env.reset(seed=int(seed))
    observations, actions = [], []
    terminated = truncated = False
    info: dict[str, Any] = {}
    while not (terminated or truncated):
        action = expert.act(obs)
        observations.append(obs)
        actions.append(action)
        obs, _, terminated, truncated, info = env.step(action)
    settings = dict(env.unwrapped.settings)
    env.close()
    return Episode(
        observations=np.stack(observations).astype(np.uint8),
        actions=np.asarray(actions, dtype=np.int64),
        pairs=expert.pairs_array(),
        success=bool(info.get("success", False)),
        env_kwargs=settings,
    )


_register()

__all__ = [
    "ENV_IDS",
    "OBJECTS",
    "TASKS",
    "THESIS_SETTINGS",
    "CountingEnv",
    "CountingExpert",
    "Episode",
    "HallwayEnv",
    "HallwayExpert",
    "OrderingEnv",
    "OrderingExpert",
    "env_kwarg_names",
    "expert_episode",
    "make_env",
    "make_expert",
    "render_observation",
]
