"""Programmed experts for the LTMB tasks, each annotating its own memory dependency pairs as it acts.

Each expert sees only what the agent sees: the 7x7x3 view at every step (``act(image)``), and keeps in memory what it
has already been shown (the start-room object, the order of appearance, the gallery counts). Whenever a choice rests
on such a memory it records a pair (p, q): the observation p it recalls for the action q it is choosing (thesis
section 3.4; the reference experts in the LTMB code record the same pairs in interleaved token indices, here they
are 0-based step indices).
"""

from __future__ import annotations

from collections import deque

import numpy as np
from minigrid.core.actions import Actions

from envs.ltmb.common import NOOP, is_door, object_at, objects_in_view

LEFT, RIGHT, FORWARD, TOGGLE = int(Actions.left), int(Actions.right), int(Actions.forward), int(Actions.toggle)


class _Expert:
    """Step counter, planned-action queue and pair list shared by the LTMB experts."""

    def __init__(self) -> None:
        self.t = 0
        self.pairs: list[tuple[int, int]] = []
        self._plan: deque[int] = deque()

    def reset(self) -> None:
        """Forget the episode (call before each new one)."""
        self.__init__()

    def act(self, image: np.ndarray) -> int:
        """Choose the action for the current view.

        Args:
            image: uint8 [7, 7, 3] view the agent has before acting (observation ``t``).

        Returns:
            A Minigrid action index.
        """
        action = self._plan.popleft() if self._plan else self._decide(np.asarray(image))
        self.t += 1
        return int(action)

    def _decide(self, image: np.ndarray) -> int:
        raise NotImplementedError

    def pairs_array(self) -> np.ndarray:
        """The recorded pairs as int64 [K, 2], sorted by (q, p)."""
        pairs = sorted(set(self.pairs), key=lambda pq: (pq[1], pq[0]))
        return np.asarray(pairs, dtype=np.int64).reshape(-1, 2)


class HallwayExpert(_Expert):
    """Hallway expert: look at the start-room object, walk the corridor, enter the hall that holds it.

    Step 0 turns left to face the start room, step 1 memorises the one object in view and turns back, then the
    expert walks east. At every corridor cell beside a pair of hall doors it compares the two hall objects (two
    cells to its left and right) with the memorised one and either passes (``forward``) or turns, opens and enters.
    Those beside-the-doors steps are the decision steps; each gets the pair (p, q) with p the step that showed the
    start-room object. An expert episode takes ``10 + 4 k`` steps for target hall k.
    """

    def __init__(self) -> None:
        super().__init__()
        self.target: int | None = None
        self.target_step = -1

    def _decide(self, image: np.ndarray) -> int:
        if self.t == 0:  # the start-room object is behind-left of the agent: turn to look at it
            return LEFT
        if self.target is None:  # facing north in the start room: the object is one ahead, one to the left
            self.target = object_at(image, 2, 5)
            assert self.target is not None, "the start-room object should be in view after turning left"
            self.target_step = self.t
            return RIGHT
        # In the corridor the view's row 6 runs across it: doors one cell to each side, hall objects two cells.
        if is_door(image, 2, 6) or is_door(image, 4, 6):
            self.pairs.append((self.target_step, self.t))
            if object_at(image, 1, 6) == self.target:
                self._plan.extend([TOGGLE, FORWARD])
                return LEFT
            if object_at(image, 5, 6) == self.target:
                self._plan.extend([TOGGLE, FORWARD])
                return RIGHT
        return FORWARD


class OrderingExpert(_Expert):
    """Ordering expert: memorise when each object first appears; answer each query with the earlier one.

    While objects are shown one at a time (view cell (3, 4)) it waits with ``done``; when two appear side by side
    (view cells (2, 4) and (4, 4)) it turns towards the one seen first, recording the pairs (p_left, q) and
    (p_right, q) with the steps where each was first seen.
    """

    def __init__(self) -> None:
        super().__init__()
        self.first_seen: dict[int, int] = {}

    def _decide(self, image: np.ndarray) -> int:
        left, right = object_at(image, 2, 4), object_at(image, 4, 4)
        if left is None or right is None:
            shown = object_at(image, 3, 4)
            if shown is not None:
                self.first_seen.setdefault(shown, self.t)
            return NOOP
        p_left, p_right = self.first_seen[left], self.first_seen[right]
        self.pairs.extend([(p_left, self.t), (p_right, self.t)])
        return LEFT if p_left < p_right else RIGHT


class CountingExpert(_Expert):
    """Counting expert: remember which gallery rooms showed which objects; in a test room go by parity.

    At the first step in each room (the whole room is in view) it reads the room: a door straight ahead (view
    cell (3, 3)) marks a gallery room, whose objects it files under this step and which it crosses with
    ``forward, forward, toggle, forward``; two doors (view cells (2, 3) and (4, 3)) mark a test room, where it counts
    the gallery rooms that showed the query object, records a pair (p, q) for each of them (p: that room's first
    step, q: this step) and walks to the green door on the left (even) or the red door on the right (odd).
    """

    def __init__(self) -> None:
        super().__init__()
        self.seen_at: dict[int, list[int]] = {}

    def _decide(self, image: np.ndarray) -> int:
        if is_door(image, 3, 3):  # gallery room
            for index in objects_in_view(image).values():
                self.seen_at.setdefault(index, []).append(self.t)
            self._plan.extend([FORWARD, TOGGLE, FORWARD])
            return FORWARD
        query = object_at(image, 3, 4)
        assert query is not None and is_door(image, 2, 3) and is_door(image, 4, 3), "not at the start of a room"
        past = self.seen_at.get(query, [])
        self.pairs.extend((p, self.t) for p in past)
        turn, back = (LEFT, RIGHT) if len(past) % 2 == 0 else (RIGHT, LEFT)
        self._plan.extend([FORWARD, back, FORWARD, FORWARD, TOGGLE, FORWARD])
        return turn
