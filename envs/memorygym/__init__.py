"""Memory Gym (Pleines et al.) with the thesis' settings: Mortar Mayhem, Mystery Path, Searing Spotlights.

The real ``memory-gym`` 1.0.2 package, installed without its pinned dependencies (its releases pin gymnasium 0.29
and pygame 2.4; it runs unchanged on gymnasium 1.4 and pygame-ce): ``pip install --no-deps memory-gym==1.0.2``.

* ``make_env(task, **settings)``: the env rollouts use, 84x84x3 uint8 frames (row 0 at the top; ``frame_size=42``
  halves them), ``Discrete(4)`` for the two Grid tasks and ``Discrete(9)`` for Searing Spotlights, stepped in a
  worker process of its own (:mod:`envs.memorygym.remote`; pygame keeps one display per process).
* ``expert_episode(task, seed=...)``: one programmed-expert demonstration with its memory dependency pairs
  (:mod:`envs.memorygym.experts`), run in this process on a :class:`LocalMemoryGymEnv` (the expert reads its state).

The three tasks are registered with :mod:`memory.data` as ``mortar-mayhem``, ``mystery-path`` and
``searing-spotlights`` (Nature-CNN embedder), so ``python -m memory.fit --task mortar-mayhem`` and
``memory.data.generation.generate_dataset`` take them. Settings are Memory Gym's reset parameters by their own names, e.g.
``{"command_count": [5]}``; see :data:`THESIS_SETTINGS`.

Examples:
    >>> episode = expert_episode("mortar-mayhem", seed=0)  # doctest: +SKIP
    >>> episode.success, episode.observations.shape  # doctest: +SKIP
    (True, (118, 84, 84, 3))
"""

from __future__ import annotations

from typing import Any

import numpy as np

from envs.memorygym.common import (
    FRAME_SHAPE,
    FRAME_SIZES,
    NUM_ACTIONS,
    TASKS,
    THESIS_SETTINGS,
    Episode,
    LocalMemoryGymEnv,
    default_settings,
    frame_shape,
    max_episode_steps,
    resolve_settings,
)
from envs.memorygym.experts import (
    AVOIDANCE_SETTINGS,
    EXPERTS,
    EXPLORATION_ORDERS,
    MortarMayhemExpert,
    MysteryPathExpert,
    SearingSpotlightsExpert,
)
from envs.memorygym.remote import RemoteMemoryGymEnv


def make_env(task: str, **settings: Any) -> RemoteMemoryGymEnv:
    """A Memory Gym env with the thesis' settings, in a worker process of its own.

    Args:
        task: ``"mortar-mayhem"``, ``"mystery-path"`` or ``"searing-spotlights"``.
        **settings: Memory Gym reset parameters overriding the thesis' settings.

    Returns:
        A gymnasium env (``max_steps`` holds its step bound); ``close()`` ends its process.

    Raises:
        ValueError: an unknown task (the message lists ``TASKS``).
        TypeError: an unknown setting (the message lists the accepted ones).
    """
    return RemoteMemoryGymEnv(task, **settings)


def make_local_env(task: str, **settings: Any) -> LocalMemoryGymEnv:
    """The same env in this process (one per process at a time); what the experts run on."""
    return LocalMemoryGymEnv(task, **settings)


def env_kwarg_names(task: str) -> tuple[str, ...]:
    """The settings ``make_env(task, ...)`` accepts: Memory Gym's reset parameter names for the task and
    ``frame_size`` (this wrapper's: 84 or 42, see :data:`FRAME_SIZES`)."""
    return tuple(sorted({*default_settings(task), "frame_size"}))


def rollout_expert(task: str, *, seed: int, env_kwargs: dict | None = None, **expert_kwargs: Any):
    """Run one expert episode and return ``(episode, expert)`` (the expert keeps what it knew, for tests).

    Args:
        task: one of ``TASKS``.
        seed: the env seed.
        env_kwargs: settings overriding the thesis' ones.
        **expert_kwargs: passed to the task's expert class (e.g. Mystery Path's ``goal_weight``).
    """
    env = LocalMemoryGymEnv(task, **(env_kwargs or {}))
    try:
        obs, _ = env.reset(seed=int(seed))
        expert = EXPERTS[task](env, **expert_kwargs)
        observations, actions = [], []
        done = False
        info: dict[str, Any] = {}
        while not done:
            action = expert.act()
            observations.append(obs)
            actions.append(action)
            obs, _, terminated, truncated, info = env.step(action)
            expert.observe()
            done = terminated or truncated
        settings = dict(env.settings)
    finally:
        env.close()
    episode = Episode(
        observations=np.stack(observations).astype(np.uint8),
        actions=np.asarray(actions, dtype=np.int64),
        pairs=expert.pairs_array(),
        success=bool(info.get("success", False)),
        env_kwargs=settings,
        seed=int(seed),
    )
    return episode, expert


# Layouts an expert cannot finish (Mystery Path: not explored within 128 steps; Searing Spotlights: cornered by the
# spotlights) with any of its variants are replaced by the layout of seed ``seed + REDRAW_OFFSET + j`` (j = 0, 1,
# ...): above every trajectory index of a dataset (n < 500,000) and below the next dataset seed's block, so no two
# trajectories share a layout.
REDRAW_OFFSET = 500_000
VARIANTS: dict[str, list[dict]] = {"mystery-path": EXPLORATION_ORDERS, "searing-spotlights": AVOIDANCE_SETTINGS}


def expert_episode(task: str, *, seed: int, env_kwargs: dict | None = None) -> Episode:
    """Roll out the programmed expert for one seeded episode and annotate its memory dependency pairs.

    Mystery Path's exploring expert runs out of the 128 steps on a few layouts (about 0.25% with its first
    exploration order, :data:`envs.memorygym.experts.EXPLORATION_ORDERS`), and Searing Spotlights' expert is
    sometimes cornered by the spotlights (a few percent with its first settings,
    :data:`envs.memorygym.experts.AVOIDANCE_SETTINGS`). There the episode is run again with the task's next variant,
    and where every variant fails (about 0.05% of Mystery Path layouts) the layout is replaced (see
    :data:`REDRAW_OFFSET`); ``Episode.seed`` says which layout was used. Each decision rests only on what the agent
    has seen, but the demonstrations are selected for success, as keeping only successful ones would select them.

    Args:
        task: one of ``TASKS``.
        seed: passed to ``reset(seed=...)``; the same seed gives the same episode.
        env_kwargs: settings overriding the thesis' ones.

    Returns:
        The :class:`Episode`: observations ``[T, 84, 84, 3]`` uint8 (``o_t`` seen before action ``t``), actions
        ``[T]``, pairs ``[K, 2]`` with ``0 <= p <= q < T``, success, the resolved settings and the env seed used.
    """
    variants = VARIANTS.get(task, [{}])
    for layout in (int(seed), *(int(seed) + REDRAW_OFFSET + j for j in range(8))):
        for kwargs in variants:
            episode, _ = rollout_expert(task, seed=layout, env_kwargs=env_kwargs, **kwargs)
            if episode.success:
                return episode
    return episode


__all__ = [
    "EXPERTS",
    "FRAME_SHAPE",
    "FRAME_SIZES",
    "NUM_ACTIONS",
    "REDRAW_OFFSET",
    "TASKS",
    "THESIS_SETTINGS",
    "VARIANTS",
    "Episode",
    "LocalMemoryGymEnv",
    "MortarMayhemExpert",
    "MysteryPathExpert",
    "RemoteMemoryGymEnv",
    "SearingSpotlightsExpert",
    "env_kwarg_names",
    "expert_episode",
    "frame_shape",
    "make_env",
    "make_local_env",
    "max_episode_steps",
    "resolve_settings",
    "rollout_expert",
]
