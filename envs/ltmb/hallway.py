"""LTMB Hallway: remember the object in the start room, then enter the side hall that holds the same object.

Layout (``length`` halls; width ``4 * length + 5``, height 9; x grows east, y grows south)::

    y=0  WWWWWWWWWWWWWWWWWWWWWWWW      outer wall
    y=1  WWWWWWWWWWWWWWWWWWWWWWWW
    y=2  WWWWWWWoWWWoWWWoWWW...WW      o: hall object behind its door (one per hall and side)
    y=3  WT..WWWDWWWDWWWDWWW...WW      T: target object in the start room, D: closed door of a hall
    y=4  W.A.....................W      A: agent start, facing east along the corridor
    y=5  W...WWWDWWWDWWWDWWW...WW
    y=6  WWWWWWWoWWWoWWWoWWW...WW
    y=7  WWWWWWWWWWWWWWWWWWWWWWWW
    y=8  WWWWWWWWWWWWWWWWWWWWWWWW

Hall j sits at column ``x = 7 + 4 j``. Facing east from the start cell the target (at (1, 3), behind the agent) is out
of view, so the agent must turn left to see it (observation 1), turn back and walk the corridor. Walking the corridor,
the view shows several hall objects at once (3 cells to each side, 7 ahead), and exactly one hall object in the whole
map matches the target, so which door to take can only be told by recalling the start room. Walls are drawn
see-through (as in the reference code) so the hall objects show behind their closed doors.

Standing on any door cell ends the episode: the right one with Minigrid's success reward ``1 - 0.9 * t / max_steps``,
any other with 0. Actions: ``left``/``right`` turn, ``forward`` moves, ``toggle`` opens the door in front; ``pickup``
and ``drop`` are no-ops here (so is ``done``).
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import numpy as np
from minigrid.core.constants import COLOR_NAMES, TILE_PIXELS
from minigrid.core.grid import Grid
from minigrid.core.world_object import Door, Wall

from envs.ltmb.common import OBJECTS, LTMBEnv, check_length, make_object

HEIGHT = 9
CORRIDOR_Y = 4
START_POS = (2, CORRIDOR_Y)
TARGET_POS = (1, CORRIDOR_Y - 1)
FIRST_HALL_X = 7
HALL_SPACING = 4


def _mission() -> str:
    return "enter the hall whose object matches the one in the start room"


def hall_x(index: int) -> int:
    """Grid column of a hall.

    Args:
        index: hall number, 0-based from the start room.

    Returns:
        The x coordinate of the hall's doors and objects.
    """
    return FIRST_HALL_X + HALL_SPACING * index


class HallwayEnv(LTMBEnv):
    """Hallway task of the Long-term Memory Benchmark (thesis appendix, "Hallway").

    Args:
        length: number of halls along the corridor (each has a door on the north and the south side).
        max_steps: truncation limit; defaults to ``8 * length + 64``, about twice the longest expert episode.
        render_mode: None or "rgb_array" (or "human").
        tile_size: pixels per cell for ``render``.

    Examples:
        >>> env = HallwayEnv(length=30)
        >>> obs, info = env.reset(seed=0)
        >>> obs["image"].shape
        (7, 7, 3)
    """

    def __init__(
        self,
        *,
        length: int = 30,
        max_steps: int | None = None,
        render_mode: str | None = None,
        tile_size: int = TILE_PIXELS,
    ) -> None:
        self.length = check_length(length)
        max_steps = 8 * self.length + 64 if max_steps is None else int(max_steps)
        self.target: int = 0  # index into OBJECTS
        self.target_hall: int = 0
        self.target_side: int = 0  # -1: north door, +1: south door
        super().__init__(
            mission_func=_mission,
            width=4 * self.length + 5,
            height=HEIGHT,
            max_steps=max_steps,
            render_mode=render_mode,
            tile_size=tile_size,
        )

    @property
    def success_pos(self) -> tuple[int, int]:
        """Grid cell of the door of the matching hall."""
        return hall_x(self.target_hall), CORRIDOR_Y + self.target_side

    def _gen_grid(self, width: int, height: int) -> None:
        self.grid = Grid(width, height)
        for x in range(width):
            for y in range(height):
                self.grid.set(x, y, Wall())
        for x in range(1, 4):  # start room, 3x3
            for y in range(CORRIDOR_Y - 1, CORRIDOR_Y + 2):
                self.grid.set(x, y, None)
        for x in range(4, width - 1):
            self.grid.set(x, CORRIDOR_Y, None)

        self.target = int(self._rand_int(0, len(OBJECTS)))
        self.target_hall = int(self._rand_int(0, self.length))
        self.target_side = -1 if self._rand_bool() else 1
        distractors = [i for i in range(len(OBJECTS)) if i != self.target]
        for hall in range(self.length):
            x = hall_x(hall)
            for side in (-1, 1):
                self.grid.set(x, CORRIDOR_Y + side, Door(self._rand_elem(COLOR_NAMES), is_open=False))
                is_target = hall == self.target_hall and side == self.target_side
                index = self.target if is_target else self._rand_elem(distractors)
                self.grid.set(x, CORRIDOR_Y + 2 * side, make_object(index))

        self.grid.set(*TARGET_POS, make_object(self.target))
        self.agent_pos = np.array(START_POS)
        self.agent_dir = 0
        self.mission = _mission()

    def step(self, action: int) -> tuple[dict[str, Any], SupportsFloat, bool, bool, dict[str, Any]]:
        """Advance one step; standing on a door ends the episode.

        Args:
            action: Minigrid action index (0..6).

        Returns:
            ``(obs, reward, terminated, truncated, info)``; on the last step ``info["success"]`` says whether the
            agent entered the matching hall.
        """
        obs, reward, terminated, truncated, info = super().step(action)
        if isinstance(self.grid.get(*self.agent_pos), Door):
            success = tuple(int(v) for v in self.agent_pos) == self.success_pos
            terminated = True
            reward = self._reward() if success else 0.0
            info["success"] = success
        elif truncated:
            info["success"] = False
        return obs, reward, terminated, truncated, info
