"""LTMB Counting: count how often objects appear in gallery rooms; in a test room take the door the parity names.

The agent walks through ``length`` rooms, one after the other, each drawn in the same 5x5 grid (passing a door
builds the next room in place). Every room starts with the agent at (2, 3) facing north; its 7x7 view then covers
the whole room::

    gallery room          test room
    y=0  WWBWW            WGWRW      B: blue exit door; G: green door (even), R: red door (odd)
    y=1  WoWoW  (o = slot) W.q.W      q: the query object
    y=2  Wo.oW            W...W
    y=3  WoAoW            W.A.W      A: agent, facing north
    y=4  WWWWW            WWWWW

A gallery room shows up to six distinct objects (each of the six slots is left empty with probability
``empty_tile_prob``); its only exit is the blue door straight ahead. A test room (each room after the first is one
with probability ``test_room_prob``) shows one query object and two doors: the agent must pass the green (left) door
when the query object has appeared an even number of times in the gallery rooms so far, the red (right) door when
odd. Query objects shown in test rooms do not count. The test room shows nothing about past rooms, so the choice needs
memory. Passing the wrong door ends the episode with reward 0; passing the last room's door ends it with Minigrid's
success reward.

Actions: ``left``/``right`` turn, ``forward`` moves, ``toggle`` opens the door in front; ``pickup``, ``drop`` and
``done`` are no-ops (picking gallery objects up would change what the agent is meant to count). An expert crosses a
gallery room in 4 steps and a test room in 7.

Deviation from the reference code: the reference drew gallery objects with replacement, so one room could hold the
same object twice; here the objects of one gallery room are distinct, so each gallery room holding the query object
accounts for exactly one appearance (and one memory dependency pair).
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import numpy as np
from minigrid.core.constants import TILE_PIXELS
from minigrid.core.grid import Grid
from minigrid.core.world_object import Door

from envs.ltmb.common import OBJECTS, LTMBEnv, check_length, make_object

SIZE = 5
AGENT_POS = (2, 3)
GALLERY_SLOTS: tuple[tuple[int, int], ...] = ((1, 1), (3, 1), (1, 2), (3, 2), (1, 3), (3, 3))
GALLERY_DOOR = (2, 0)
EVEN_DOOR = (1, 0)  # green, to the agent's left
ODD_DOOR = (3, 0)  # red, to the agent's right
QUERY_POS = (2, 1)


def _mission() -> str:
    return "count the objects in the galleries; in a test room take the green door if the query count is even, else red"


class CountingEnv(LTMBEnv):
    """Counting task of the Long-term Memory Benchmark (thesis appendix, "Counting").

    Args:
        length: number of rooms in an episode (the first is always a gallery room).
        test_room_prob: probability that a room after the first is a test room.
        empty_tile_prob: probability that a gallery slot is left empty.
        max_steps: truncation limit; defaults to ``10 * length`` (an expert needs at most ``7 * length - 3``).
        render_mode: None or "rgb_array" (or "human").
        tile_size: pixels per cell for ``render``.
    """

    SETTINGS = ("length", "test_room_prob", "empty_tile_prob", "max_steps")

    def __init__(
        self,
        *,
        length: int = 20,
        test_room_prob: float = 0.3,
        empty_tile_prob: float = 0.1,
        max_steps: int | None = None,
        render_mode: str | None = None,
        tile_size: int = TILE_PIXELS,
    ) -> None:
        self.length = check_length(length)
        if not 0.0 <= float(test_room_prob) <= 1.0:
            raise ValueError(f"test_room_prob must be in [0, 1], got {test_room_prob}")
        if not 0.0 <= float(empty_tile_prob) <= 1.0:
            raise ValueError(f"empty_tile_prob must be in [0, 1], got {empty_tile_prob}")
        self.test_room_prob = float(test_room_prob)
        self.empty_tile_prob = float(empty_tile_prob)
        max_steps = 10 * self.length if max_steps is None else int(max_steps)
        self.room_index = 0
        self.is_test_room = False
        self.query: int = 0  # index into OBJECTS of the current test room's query
        self.counts = np.zeros(len(OBJECTS), dtype=np.int64)  # gallery appearances so far
        super().__init__(
            mission_func=_mission,
            width=SIZE,
            height=SIZE,
            max_steps=max_steps,
            render_mode=render_mode,
            tile_size=tile_size,
        )

    @property
    def correct_door(self) -> tuple[int, int]:
        """Grid cell of the door that passes the current room."""
        if not self.is_test_room:
            return GALLERY_DOOR
        return EVEN_DOOR if self.counts[self.query] % 2 == 0 else ODD_DOOR

    def _new_room(self) -> None:
        self.grid = Grid(self.width, self.height)
        self.grid.wall_rect(0, 0, self.width, self.height)
        self.is_test_room = self.room_index > 0 and self._rand_float(0.0, 1.0) < self.test_room_prob
        if self.is_test_room:
            self.grid.set(*EVEN_DOOR, Door("green", is_open=False))
            self.grid.set(*ODD_DOOR, Door("red", is_open=False))
            self.query = int(self._rand_int(0, len(OBJECTS)))
            self.grid.set(*QUERY_POS, make_object(self.query))
        else:
            self.grid.set(*GALLERY_DOOR, Door("blue", is_open=False))
            shown = self.np_random.choice(len(OBJECTS), size=len(GALLERY_SLOTS), replace=False)
            keep = self.np_random.random(len(GALLERY_SLOTS)) >= self.empty_tile_prob
            for pos, index, kept in zip(GALLERY_SLOTS, shown, keep):
                if kept:
                    self.grid.set(*pos, make_object(int(index)))
                    self.counts[int(index)] += 1
        self.agent_pos = np.array(AGENT_POS)
        self.agent_dir = 3

    def _gen_grid(self, width: int, height: int) -> None:
        self.room_index = 0
        self.counts = np.zeros(len(OBJECTS), dtype=np.int64)
        self._new_room()
        self.mission = _mission()

    def step(self, action: int) -> tuple[dict[str, Any], SupportsFloat, bool, bool, dict[str, Any]]:
        """Advance one step; standing in a doorway passes the room (or fails a test room).

        Args:
            action: Minigrid action index (0..6).

        Returns:
            ``(obs, reward, terminated, truncated, info)``; on the last step ``info["success"]`` says whether all
            rooms were passed.
        """
        obs, reward, terminated, truncated, info = super().step(action)
        pos = tuple(int(v) for v in self.agent_pos)
        if pos[1] == 0:  # the only open cells in the top wall are doors
            if pos != self.correct_door:
                terminated, reward, info["success"] = True, 0.0, False
            elif self.room_index == self.length - 1:
                terminated, reward, info["success"] = True, self._reward(), True
            else:
                self.room_index += 1
                self._new_room()
                obs = self.gen_obs()
        if truncated and not terminated:
            info["success"] = False
        return obs, reward, terminated, truncated, info
