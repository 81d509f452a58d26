"""LTMB Ordering: watch the 18 objects appear one by one, then keep picking whichever of two appeared first.

Layout: a 7x7 room; the agent stands at (3, 5) facing north and never moves, so its 7x7 view covers the whole room::

    y=0  WWWWWWW
    y=1  W.....W
    y=2  W.....W
    y=3  W.LSR.W      S: the shown object (steps 0..17); L, R: the two objects of a query (steps 18..)
    y=4  W.....W
    y=5  W..A..W      A: agent, facing north
    y=6  WWWWWWW

Steps 0..17 show the 18 (type, colour) objects in a random order, one per step, in front of the agent (view cell
(3, 4)); whatever the agent does then is ignored. Each of the next ``length`` steps shows two of them side by side
(view cells (2, 4) and (4, 4)) and nothing else, so which came first can only be recalled: action ``left`` (0) picks
the left object, ``right`` (1) the right one. The right pick moves on to the next query, any other action ends the
episode with reward 0; after ``length`` right picks the episode ends with Minigrid's success reward. An expert
episode is ``18 + length`` steps (68 at the thesis' length 50).

The reference implementation drew the order with Python's global ``random`` and so could not be replayed from a
seed; here the order and the queries come from ``self.np_random``.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import numpy as np
from minigrid.core.actions import Actions
from minigrid.core.constants import TILE_PIXELS
from minigrid.core.grid import Grid

from envs.ltmb.common import NOOP, OBJECTS, LTMBEnv, check_length, make_object

SIZE = 7
AGENT_POS = (3, 5)
SHOW_POS = (3, 3)
LEFT_POS = (2, 3)
RIGHT_POS = (4, 3)
NUM_SHOWN = len(OBJECTS)  # 18


def _mission() -> str:
    return "remember the order the objects appear in, then pick the one of two that appeared first"


class OrderingEnv(LTMBEnv):
    """Ordering task of the Long-term Memory Benchmark (thesis appendix, "Ordering").

    Args:
        length: number of queries after the 18 objects are shown.
        max_steps: truncation limit; defaults to ``2 * (18 + length)`` (every step advances the episode, so an
            episode never reaches it; it is there to satisfy Minigrid).
        render_mode: None or "rgb_array" (or "human").
        tile_size: pixels per cell for ``render``.
    """

    def __init__(
        self,
        *,
        length: int = 50,
        max_steps: int | None = None,
        render_mode: str | None = None,
        tile_size: int = TILE_PIXELS,
    ) -> None:
        self.length = check_length(length)
        max_steps = 2 * (NUM_SHOWN + self.length) if max_steps is None else int(max_steps)
        self.order: np.ndarray = np.arange(NUM_SHOWN)  # order[i]: index into OBJECTS shown at step i
        self.query: tuple[int, int] = (0, 1)  # (left, right) object indices of the current query
        self.phase_step = 0
        super().__init__(
            mission_func=_mission,
            width=SIZE,
            height=SIZE,
            max_steps=max_steps,
            render_mode=render_mode,
            tile_size=tile_size,
        )

    def first_seen(self, index: int) -> int:
        """Step (0-based) at which object ``OBJECTS[index]`` was shown."""
        return int(np.flatnonzero(self.order == index)[0])

    @property
    def correct_action(self) -> int:
        """The action that answers the current query (only meaningful from step 18 on)."""
        left, right = self.query
        return int(Actions.left) if self.first_seen(left) < self.first_seen(right) else int(Actions.right)

    def _show(self) -> None:
        for pos in (SHOW_POS, LEFT_POS, RIGHT_POS):
            self.grid.set(*pos, None)
        if self.phase_step < NUM_SHOWN:
            self.grid.set(*SHOW_POS, make_object(int(self.order[self.phase_step])))
        else:
            left, right = self.np_random.choice(NUM_SHOWN, size=2, replace=False)
            self.query = (int(left), int(right))
            self.grid.set(*LEFT_POS, make_object(self.query[0]))
            self.grid.set(*RIGHT_POS, make_object(self.query[1]))

    def _gen_grid(self, width: int, height: int) -> None:
        self.grid = Grid(width, height)
        self.grid.wall_rect(0, 0, width, height)
        self.order = self.np_random.permutation(NUM_SHOWN)
        self.phase_step = 0
        self._show()
        self.agent_pos = np.array(AGENT_POS)
        self.agent_dir = 3
        self.mission = _mission()

    def step(self, action: int) -> tuple[dict[str, Any], SupportsFloat, bool, bool, dict[str, Any]]:
        """Advance one step: show the next object or judge the pick and show the next query.

        Args:
            action: Minigrid action index; only ``left`` (0) and ``right`` (1) answer a query.

        Returns:
            ``(obs, reward, terminated, truncated, info)``; on the last step ``info["success"]`` says whether every
            query was answered correctly.
        """
        wrong = self.phase_step >= NUM_SHOWN and int(action) != self.correct_action
        done = wrong or self.phase_step + 1 == NUM_SHOWN + self.length
        if not done:
            self.phase_step += 1
            self._show()
        # The agent stays put; the base step only counts the step, checks truncation and renders the view.
        obs, reward, terminated, truncated, info = super().step(NOOP)
        if done:
            terminated = True
            info["success"] = not wrong
            reward = 0.0 if wrong else self._reward()
        elif truncated:
            info["success"] = False
        return obs, reward, terminated, truncated, info
