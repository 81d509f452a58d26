"""Shared pieces of the Long-term Memory Benchmark (LTMB): objects, view lookups, the episode record, rendering.

LTMB (Yue, thesis chapter 3 and appendix "Environment Descriptions") has three Minigrid tasks, Hallway, Ordering and
Counting, that all use the 18 coloured objects {key, ball, box} x {6 Minigrid colours} and the standard 7x7x3
partial view. This file holds what the three environments, their experts and the annotation tool share.

The partial view ``image[x, y]`` is Minigrid's: ``x`` runs left to right across the agent's view (column 3 is the
agent's own column) and ``y`` runs from the farthest row (0) to the agent's row (6); the agent sits at (3, 6) looking
"up" the image. Each cell is ``(OBJECT_IDX, COLOR_IDX, STATE)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, SupportsFloat

import numpy as np
from minigrid.core.actions import Actions
from minigrid.core.constants import COLOR_NAMES, COLOR_TO_IDX, IDX_TO_COLOR, IDX_TO_OBJECT, OBJECT_TO_IDX, TILE_PIXELS
from minigrid.core.grid import Grid
from minigrid.core.world_object import Ball, Box, Key, WorldObj
from minigrid.core.mission import MissionSpace
from minigrid.minigrid_env import MiniGridEnv

AGENT_VIEW_POS: tuple[int, int] = (3, 6)  # where the agent sits in its own 7x7 view
OBJECT_TYPES: tuple[str, ...] = ("key", "ball", "box")
# The 18 (type, colour) pairs every task draws from, in a fixed order so that an index names an object.
OBJECTS: tuple[tuple[str, str], ...] = tuple((kind, color) for kind in OBJECT_TYPES for color in COLOR_NAMES)
_OBJECT_CLASSES: dict[str, type[WorldObj]] = {"key": Key, "ball": Ball, "box": Box}
# Actions that would let the agent rearrange the evidence (pick an object up, drop it elsewhere); every LTMB task
# turns them into the no-op ``done`` so the world the agent remembers stays as it was shown.
DISABLED_ACTIONS: frozenset[int] = frozenset({int(Actions.pickup), int(Actions.drop)})
NOOP: int = int(Actions.done)


def make_object(index: int) -> WorldObj:
    """Build the Minigrid object named by an index into ``OBJECTS``.

    Args:
        index: position in ``OBJECTS`` (0..17).

    Returns:
        A fresh ``Key``, ``Ball`` or ``Box`` of the right colour.
    """
    kind, color = OBJECTS[index]
    return _OBJECT_CLASSES[kind](color)


def object_code(index: int) -> tuple[int, int]:
    """The (OBJECT_IDX, COLOR_IDX) an object of ``OBJECTS[index]`` has in an encoded view.

    Args:
        index: position in ``OBJECTS``.

    Returns:
        ``(type_idx, color_idx)`` as Minigrid encodes them.
    """
    kind, color = OBJECTS[index]
    return OBJECT_TO_IDX[kind], COLOR_TO_IDX[color]


def object_at(image: np.ndarray, x: int, y: int) -> int | None:
    """Which of the 18 LTMB objects a view cell shows.

    Args:
        image: uint8 [7, 7, 3] partial view.
        x: view column (0..6, 3 is the agent's column).
        y: view row (0 is farthest, 6 is the agent's row).

    Returns:
        The index into ``OBJECTS``, or None where the cell holds no key, ball or box.
    """
    kind = IDX_TO_OBJECT[int(image[x, y, 0])]
    if kind not in _OBJECT_CLASSES:
        return None
    return OBJECTS.index((kind, IDX_TO_COLOR[int(image[x, y, 1])]))


def objects_in_view(image: np.ndarray) -> dict[tuple[int, int], int]:
    """All LTMB objects a partial view shows.

    Args:
        image: uint8 [7, 7, 3] partial view.

    Returns:
        ``{(x, y): object index}`` for every view cell holding a key, ball or box.
    """
    found = {}
    for x, y in zip(*np.nonzero(np.isin(image[..., 0], [OBJECT_TO_IDX[k] for k in OBJECT_TYPES]))):
        found[(int(x), int(y))] = object_at(image, int(x), int(y))
    return found


def view_shows(image: np.ndarray, index: int) -> bool:
    """Whether a partial view shows object ``OBJECTS[index]`` anywhere.

    Args:
        image: uint8 [7, 7, 3] partial view.
        index: position in ``OBJECTS``.

    Returns:
        True when some cell encodes that type and colour.
    """
    type_idx, color_idx = object_code(index)
    return bool(np.any((image[..., 0] == type_idx) & (image[..., 1] == color_idx)))


def is_door(image: np.ndarray, x: int, y: int) -> bool:
    """Whether a view cell shows a door (open or closed).

    Args:
        image: uint8 [7, 7, 3] partial view.
        x: view column.
        y: view row.

    Returns:
        True for a door cell.
    """
    return int(image[x, y, 0]) == OBJECT_TO_IDX["door"]


def render_observation(obs: np.ndarray, *, tile_size: int = TILE_PIXELS) -> np.ndarray:
    """Draw a stored 7x7x3 partial view the way Minigrid draws the agent's point of view.

    This is ``MiniGridEnv.get_pov_render`` for an observation that is no longer tied to a live environment: the
    encoding is decoded with ``Grid.decode`` and drawn with the agent at the bottom centre facing up, unseen cells
    left dark and seen ones highlighted, so a frame from a dataset matches ``env.get_frame(agent_pov=True)``.

    Args:
        obs: uint8 [7, 7, 3] Minigrid partial view (``obs["image"]``).
        tile_size: pixels per cell.

    Returns:
        uint8 RGB image [7 * tile_size, 7 * tile_size, 3].

    Examples:
        >>> from envs.ltmb import make_env
        >>> env = make_env("hallway")
        >>> obs, _ = env.reset(seed=0)
        >>> render_observation(obs).shape
        (224, 224, 3)
    """
    obs = np.asarray(obs)
    if obs.shape != (7, 7, 3):
        raise ValueError(f"expected a [7, 7, 3] Minigrid partial view, got shape {obs.shape}")
    grid, vis_mask = Grid.decode(obs)
    return grid.render(tile_size, agent_pos=AGENT_VIEW_POS, agent_dir=3, highlight_mask=vis_mask)


def check_reset_options(env_name: str, options: dict[str, Any] | None) -> None:
    """Reject reset options: LTMB episodes are configured at construction only.

    Args:
        env_name: class name, for the message.
        options: what ``reset(options=...)`` received.

    Raises:
        ValueError: when options name any key.
    """
    if options:
        raise ValueError(f"{env_name}.reset accepts no options (configure it at construction), got {sorted(options)}")


def check_length(length: int) -> int:
    """``length`` as an int, checked: every LTMB task needs at least one hall, query or room.

    Raises:
        ValueError: when it is below 1.
    """
    if int(length) < 1:
        raise ValueError(f"length must be >= 1, got {length}")
    return int(length)


class LTMBEnv(MiniGridEnv):
    """Base of the LTMB environments: episodes configured at construction, every random choice from ``np_random``.

    ``pickup`` and ``drop`` are no-ops in every task (:data:`DISABLED_ACTIONS`), so the world the agent remembers
    stays as it was shown.

    Args:
        mission_func: returns the mission string (a module-level function, so the env pickles).
        width, height: grid size in cells.
        max_steps: episode truncation.
        render_mode, tile_size: as in :class:`minigrid.minigrid_env.MiniGridEnv`.
    """

    # the constructor keywords :attr:`settings` reports (each an attribute of the same name)
    SETTINGS: tuple[str, ...] = ("length", "max_steps")

    def __init__(
        self, *, mission_func: Callable[[], str], width: int, height: int, max_steps: int, render_mode: str | None, tile_size: int
    ) -> None:
        # walls are see-through so hall and gallery objects show in the partial view behind doors and walls
        super().__init__(
            mission_space=MissionSpace(mission_func=mission_func),
            width=width,
            height=height,
            max_steps=max_steps,
            see_through_walls=True,
            render_mode=render_mode,
            tile_size=tile_size,
        )

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Start an episode; the whole layout is drawn from ``self.np_random`` seeded here.

        Args:
            seed: seeds ``self.np_random`` (same seed, same episode).
            options: must be empty; the task is configured at construction.

        Returns:
            The Minigrid observation dict and an empty info dict.
        """
        check_reset_options(type(self).__name__, options)
        return super().reset(seed=seed)

    @property
    def settings(self) -> dict[str, Any]:
        """The resolved constructor settings (what ``make_env(task, **settings)`` rebuilds)."""
        return {key: getattr(self, key) for key in self.SETTINGS}

    def step(self, action: int) -> tuple[dict[str, Any], SupportsFloat, bool, bool, dict[str, Any]]:
        """Minigrid's step, with the disabled actions turned into the no-op."""
        return super().step(NOOP if int(action) in DISABLED_ACTIONS else action)


@dataclass
class Episode:
    """One expert demonstration with its memory dependency pairs (thesis section 3.4).

    Attributes:
        observations: uint8 [T, 7, 7, 3]; ``observations[t]`` is the view the agent had before choosing action t.
        actions: int64 [T], Minigrid action indices.
        pairs: int64 [K, 2], rows (p, q) with 0 <= p <= q < T: observation p is recalled to choose action q.
        success: whether the episode ended in the task's success.
        env_kwargs: the resolved environment settings the episode ran under (``make_env(task, **env_kwargs)``
            rebuilds the environment).
    """

    observations: np.ndarray
    actions: np.ndarray
    pairs: np.ndarray
    success: bool
    env_kwargs: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.actions.shape[0])
