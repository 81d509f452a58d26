"""Programmed experts for the Memory Gym tasks, each annotating its memory dependency pairs as it acts.

The experts read the env's internal state (``LocalMemoryGymEnv.raw``), but each acts only on what the agent could
know from its own past observations, so that a learner can imitate it (thesis section 3.4, appendix "Environment
Descriptions"):

* **Mortar Mayhem** shows every command before any is executed, and the agent sees itself on the arena: the expert
  reads the command list and its position directly, but it does not start walking before the agent can tell that
  the display has ended (with a varying command count that is one step late). Pair ``(p_k, q)`` for every step ``q`` spent walking to command
  ``k``'s tile, ``p_k`` the first observation that showed command ``k``.
* **Mystery Path** hides its path. The expert explores: it keeps the cells it has stood on (on the path) and the
  cells it fell off at (seen from the red cross), steps onto an unknown cell beside a known one, is sent back to the
  origin when it falls, and walks back over known cells only. It never reads the hidden path. Pairs ``(p, q)`` for
  every earlier observation ``p`` that showed the agent on a cell adjacent to its cell at ``q``.
* **Searing Spotlights** shows the agent, coin and exit only until the lights are off (6 steps); from then on the
  agent's position follows from its start and its moves, so the expert reads it directly, and it reads the coin, the
  exit and the spotlights (visible as lit discs) too. It walks to the coin, then the exit, choosing each move so that
  it keeps out of every spotlight with a margin. Pairs ``(p, q)`` for every ``p < q`` (start position and all moves).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from envs.memorygym.common import (
    FORWARD,
    LEFT,
    NOOP,
    RIGHT,
    LocalMemoryGymEnv,
    flat_to_multi,
)

# Memory Gym's GridCharacterController: rotation 0 faces north (y - 1), 90 west, 180 south, 270 east; LEFT adds 90.
_HEADING = {0: (0, -1), 90: (-1, 0), 180: (0, 1), 270: (1, 0)}
_ROTATION_OF = {v: k for k, v in _HEADING.items()}


def turn_towards(rotation: int, direction: tuple[int, int]) -> int:
    """The grid action that makes progress towards a neighbouring cell: forward when facing it, else a turn.

    Args:
        rotation: the agent's rotation in degrees (0, 90, 180, 270).
        direction: ``(dx, dy)``, one of the four unit steps.

    Returns:
        ``FORWARD``, ``LEFT`` (also for a half turn) or ``RIGHT``.
    """
    diff = (_ROTATION_OF[direction] - int(rotation)) % 360
    return FORWARD if diff == 0 else RIGHT if diff == 270 else LEFT


class _Expert:
    """Step counter and pair list shared by the experts."""

    def __init__(self, env: LocalMemoryGymEnv) -> None:
        self.env = env
        self.raw = env.raw
        self.t = 0
        self.pairs: list[tuple[int, int]] = []

    def act(self) -> int:
        """The action for observation ``t`` (the env's state before step ``t``)."""
        raise NotImplementedError

    def observe(self) -> None:
        """Called after each step (the env now shows observation ``t + 1``)."""
        self.t += 1

    def pairs_array(self) -> np.ndarray:
        """The recorded pairs as int64 ``[K, 2]``, sorted by (q, p), without duplicates."""
        pairs = sorted(set(self.pairs), key=lambda pq: (pq[1], pq[0]))
        return np.asarray(pairs, dtype=np.int64).reshape(-1, 2)


class MortarMayhemExpert(_Expert):
    """Mortar Mayhem Grid: wait while the commands are shown, then walk to each command's tile in time.

    During the show phase the agent cannot move (its actions are ignored) and the expert waits with ``nop``. Then,
    for each command ``k`` in turn, while the tiles are blue it turns towards command ``k``'s tile and steps onto it
    (at most a half turn and one step, within the 6 steps before the check), recording ``(p_k, q)`` at every such
    step ``q``; while the tiles are red (the check, 2 steps) it stays. ``p_k`` is the first observation showing
    command ``k``: the show list holds each command for ``command_show_duration`` frames then a blank
    ``command_show_delay`` frames, and observation ``t`` shows entry ``t``.

    The first execution step shows the show list's last blank, which looks like the blank between two commands. Where
    the episode's command count is the largest the settings allow (always, at the thesis' fixed 10), the agent knows
    no command follows and the expert starts at once. Otherwise (``command_count`` such as ``[8, 9, 10]``) the agent
    cannot tell the display has ended until it has seen more blank frames in a row than the longest allowed delay, so
    the expert waits that long (``wait`` steps, no pairs: nothing is recalled) before walking; an expert that moved at
    once would act on the hidden command count, and a learner imitating it fails the first command.
    """

    def __init__(self, env: LocalMemoryGymEnv) -> None:
        super().__init__(env)
        shown = list(self.raw._command_visualization_clone)
        n = int(self.raw.num_commands)
        period = len(shown) // n
        self.shown_at = [k * period for k in range(n)]
        for k, p in enumerate(self.shown_at):
            assert shown[p] == self.raw._commands[k], "the show list is not command-major"
        params = self.raw.reset_params
        delay = sum(1 for entry in shown[:period] if entry == "")
        ambiguous = n < max(params["command_count"])
        self.wait = int(max(params["command_show_delay"])) - delay + 1 if ambiguous else 0
        # The agent can move from step len(shown) - 1 on (observation t shows entry t); it walks from here.
        self.walk_from = len(shown) - 1 + self.wait

    def act(self) -> int:
        raw = self.raw
        if raw._command_visualization or raw.arena.tiles_on:
            return NOOP  # commands still being shown (actions ignored), or the tiles are being checked
        if self.t < self.walk_from:
            return NOOP  # the display might still go on, as far as the agent can tell
        k = int(raw._current_command)
        self.pairs.append((self.shown_at[k], self.t))
        x, y = (int(v) for v in raw.agent.grid_position)
        tx, ty = (int(v) for v in raw._target_pos)
        if (x, y) == (tx, ty):
            return NOOP
        return turn_towards(raw.agent.rotation, (tx - x, ty - y))


class MysteryPathExpert(_Expert):
    """Mystery Path Grid with origin and goal hidden: explore, remember, walk back over known cells.

    Memory: ``on_path`` (cells the agent has stood on without falling, in the order found; the origin first) and
    ``off_path`` (cells it fell off at, seen from the red cross). Standing on a known cell, it picks a *frontier
    move*: a step from a known cell onto an in-grid neighbour that is neither known on nor known off. The path goes on
    from the last cell found on it, so frontier moves from the most recently found cell come first (depth first);
    among those, the score is ``goal_weight`` times the neighbour's distance to the far edge (the goal lies on the
    edge opposite the origin; a corner origin leaves two candidate edges) plus the turns and steps to get there over
    known cells. It walks there over known cells only, then steps onto the unknown cell: on the path it goes on from
    there; off it, the env shows a red cross, ignores the next action (the expert sends ``nop``) and puts the agent
    back at the origin. The episode ends on the (hidden) goal cell.

    Args:
        env: the local env.
        goal_weight: weight of the distance to the far edge against the cost of getting to a frontier move.
        depth_first: rank frontier moves by how recently their known cell was found first (else by score alone).
    """

    def __init__(self, env: LocalMemoryGymEnv, *, goal_weight: float = 3.0, depth_first: bool = True) -> None:
        super().__init__(env)
        self.size = int(self.raw.grid_dim)
        self.goal_weight = float(goal_weight)
        self.depth_first = bool(depth_first)
        self.origin = self._cell()
        self.found: list[tuple[int, int]] = [self.origin]  # known on-path cells in the order found
        self.on_path: set[tuple[int, int]] = {self.origin}
        self.off_path: set[tuple[int, int]] = set()
        self.cells: list[tuple[int, int]] = [self.origin]  # the cell observation t shows the agent on
        self.falls = 0
        self.explore_steps: list[int] = []  # steps q whose move went onto an unknown cell
        ox, oy = self.origin
        edge = self.size - 1
        self.far_edges = [d for d, near in (("x", ox == 0), ("X", ox == edge), ("y", oy == 0), ("Y", oy == edge)) if near]

    def _cell(self) -> tuple[int, int]:
        x, y = self.raw.agent.grid_position
        return int(x), int(y)

    def _to_far_edge(self, cell: tuple[int, int]) -> int:
        x, y = cell
        edge = self.size - 1
        dist = {"x": edge - x, "X": x, "y": edge - y, "Y": y}
        return min(dist[d] for d in self.far_edges)

    def _inside(self, cell: tuple[int, int]) -> bool:
        return 0 <= cell[0] < self.size and 0 <= cell[1] < self.size

    def _plan(self) -> int:
        """First action of the best walk over known cells that ends stepping onto an unknown cell."""
        age = {cell: len(self.found) - 1 - i for i, cell in enumerate(self.found)}  # 0: found last
        start = (self._cell(), int(self.raw.agent.rotation))
        dist = {start: 0}
        first: dict[tuple, int] = {start: -1}
        queue = deque([start])
        best: tuple | None = None  # (rank, order, first action)
        order = 0
        while queue:  # breadth-first over (cell, rotation): every action costs one step
            state = queue.popleft()
            (x, y), rot = state
            d = dist[state]
            dx, dy = _HEADING[rot]
            ahead = (x + dx, y + dy)
            if self._inside(ahead) and ahead not in self.on_path and ahead not in self.off_path:
                action = FORWARD if first[state] == -1 else first[state]
                score = d + 1 + self.goal_weight * self._to_far_edge(ahead)
                rank = (age[(x, y)] if self.depth_first else 0, score)
                if best is None or (rank, order) < best[:2]:
                    best = (rank, order, action)
                order += 1
            successors = [((x, y), (rot + 90) % 360, LEFT), ((x, y), (rot - 90) % 360, RIGHT)]
            if self._inside(ahead) and ahead in self.on_path:
                successors.append((ahead, rot, FORWARD))
            for cell, r, action in successors:
                nxt = (cell, r)
                if nxt not in dist:
                    dist[nxt] = d + 1
                    first[nxt] = action if first[state] == -1 else first[state]
                    queue.append(nxt)
        assert best is not None, "no unknown cell next to the known path (the goal should have been reached)"
        return best[2]

    def act(self) -> int:
        # Pairs: every earlier observation that showed the agent on a cell adjacent to its current one.
        x, y = self.cells[self.t]
        self.pairs.extend((p, self.t) for p, (px, py) in enumerate(self.cells[: self.t]) if abs(px - x) + abs(py - y) == 1)
        if self.raw.is_off_path:
            return NOOP  # the env ignores this action and puts the agent back at the origin
        action = self._plan()
        if action == FORWARD:
            dx, dy = _HEADING[int(self.raw.agent.rotation)]
            if (x + dx, y + dy) not in self.on_path:
                self.explore_steps.append(self.t)
        return action

    def observe(self) -> None:
        super().observe()
        cell = self._cell()
        self.cells.append(cell)
        if self.raw.is_off_path:  # the frame shows the red cross on this cell
            self.off_path.add(cell)
            self.falls += 1
        elif cell not in self.on_path:
            self.on_path.add(cell)
            self.found.append(cell)


class SearingSpotlightsExpert(_Expert):
    """Searing Spotlights: to the coin, then to the open exit, keeping out of the spotlights.

    Each step it predicts where every spotlight will be when the env checks for hits (Memory Gym moves the agent,
    then moves each spotlight by its speed and checks), and where it will be ``lookahead`` steps later, and scores
    the 9 moves: a move is safe when it ends more than ``margin`` pixels from every spotlight's edge now and clear of
    them later; among the safe ones it takes the one that ends nearest the target, counting up to ``room`` pixels of
    later clearance in its favour (so it backs off from an approaching spotlight before it is cornered); when no
    move is safe it takes the one with the most clearance.

    When it has come no nearer its target for ``patience`` steps (a spotlight sits on the coin or the exit, or keeps
    pushing it along a wall), it stops evading and heads for the target: of the moves that bring it nearer, one that
    stays out of the spotlights this step if there is one, else the nearest, taking hits, as long as it has more
    than ``reserve`` health left. Waiting does not help there: Memory Gym spawns spotlights ever faster, so an agent
    held off its target is pushed further away the longer it waits (see ``docs/results/memory-fidelity.md``).

    Args:
        env: the local env.
        margin: pixels of clearance kept between the agent's disc and a spotlight's.
        lookahead: how many steps ahead the spotlights are also checked.
        room: the most clearance that counts against the distance to the target.
        patience: steps without coming nearer the target before it heads straight there (None: never).
        reserve: the health it keeps: it heads straight only while it has more than this left.
    """

    def __init__(self, env: LocalMemoryGymEnv, *, margin: float = 2.0, lookahead: int = 2, room: float = 5.0,
                 patience: int | None = 10, reserve: float = 1.0) -> None:
        super().__init__(env)
        self.margin, self.lookahead, self.room = float(margin), int(lookahead), float(room)
        self.patience, self.reserve = patience, float(reserve)
        self.hits = 0
        self.straight_from: int | None = None  # the step it began heading straight, for the current target
        self._aim: tuple[float, float] | None = None
        self._nearest = math.inf
        self._stalled = 0

    def _moved(self, action: int) -> tuple[float, float]:
        """Where a move puts the agent (Memory Gym's CharacterController.step, without changing it)."""
        agent, bound = self.raw.agent, self.raw.walkable_rect
        h, v = flat_to_multi(action)
        vx = -1 if h == 1 else 1 if h == 2 else 0
        vy = -1 if v == 1 else 1 if v == 2 else 0
        norm = math.hypot(vx, vy)
        if norm:
            vx, vy = int(vx / norm * agent.speed), int(vy / norm * agent.speed)
        x, y = agent.rect.center[0] + vx, agent.rect.center[1] + vy
        r = agent.radius
        x = min(max(x, bound.topleft[0] + r), bound.bottomright[0] - r)
        y = min(max(y, bound.topleft[1] + r), bound.bottomright[1] - r)
        return float(x), float(y)

    def _spots(self, ahead: int = 0) -> list[tuple[float, float, float]]:
        """``(x, y, radius)`` of every spotlight at the coming step's hit check, or ``ahead`` steps after it."""
        out = []
        for spot in self.raw.spotlights:
            if spot.done:
                continue
            t = min(1.0, spot.t + ahead * spot.speed)
            loc = spot.spawn_location.lerp(spot.target_location.lerp(spot.offset_location, t), t)
            out.append((float(loc.x), float(loc.y), float(spot.radius)))
        return out

    def _target(self) -> tuple[float, float]:
        raw = self.raw
        location = raw.coins[0].location if raw.coins else raw.exit.location
        return float(location[0]), float(location[1])

    def _impatient(self, tx: float, ty: float) -> bool:
        """Whether it walks straight to the target now (see the class docstring)."""
        if (tx, ty) != self._aim:  # a new target (the coin was collected): patience again
            self._aim, self._nearest, self._stalled, self.straight_from = (tx, ty), math.inf, 0, None
        x, y = self.raw.agent.rect.center
        distance = math.hypot(x - tx, y - ty)
        if distance < self._nearest - 0.5:
            self._nearest, self._stalled = distance, 0
        else:
            self._stalled += 1
        if self.straight_from is None and self.patience is not None and self._stalled >= self.patience:
            self.straight_from = self.t
        return self.straight_from is not None and float(self.raw.current_agent_health) > self.reserve

    def act(self) -> int:
        self.pairs.extend((p, self.t) for p in range(self.t))
        now, later = self._spots(), self._spots(self.lookahead)
        agent_r = float(self.raw.agent.radius)
        tx, ty = self._target()
        impatient = self._impatient(tx, ty)
        scored = []
        for action in range(9):
            x, y = self._moved(action)
            clear_now = min((math.hypot(x - sx, y - sy) - r - agent_r for sx, sy, r in now), default=math.inf)
            clear_later = min((math.hypot(x - sx, y - sy) - r - agent_r for sx, sy, r in later), default=math.inf)
            # Keep away from spotlights coming closer before they corner the agent: up to ``room`` pixels of
            # clearance in a few steps count against the distance to the target.
            score = math.hypot(x - tx, y - ty) - 0.5 * min(clear_later, self.room)
            scored.append((min(clear_now, clear_later), clear_now, score, action))
        if impatient:
            # Straight on, but through a gap where the step itself stays clear of the spotlights.
            x0, y0 = self.raw.agent.rect.center
            here = math.hypot(x0 - tx, y0 - ty)
            ahead = [(math.hypot(*np.subtract(self._moved(a), (tx, ty))), cn, a) for _, cn, _, a in scored]
            onward = [s for s in ahead if s[0] < here - 1.0]
            return min(onward or ahead, key=lambda s: (s[1] <= 0, s[0], s[2]))[2]
        safe = [s for s in scored if s[1] > self.margin and s[0] > 0]
        if safe:
            return min(safe, key=lambda s: (s[2], s[3]))[3]
        return max(scored, key=lambda s: (s[0], -s[2]))[3]

    def observe(self) -> None:
        before = self.hits
        super().observe()
        health = self.raw.current_agent_health
        self.hits = round(self.raw.agent_health - health)
        assert self.hits >= before


# Mystery Path: the exploration orders expert_episode tries in turn. Measured over 3,000 generated paths, the path
# goes on towards the far edge 72% of the time where that is straight ahead and 65% where it takes a turn, sideways
# 44% (straight) and 18% (turn), and away from the far edge 0.1%: goal_weight 3 with depth_first tries a cell's
# neighbours in exactly that order. The first order succeeds on about 99.6% of layouts; see expert_episode.
EXPLORATION_ORDERS: list[dict] = [
    {"goal_weight": 3.0, "depth_first": True},
    {"goal_weight": 1.0, "depth_first": True},
    {"goal_weight": 10.0, "depth_first": False},
    {"goal_weight": 0.0, "depth_first": True},
    {"goal_weight": 4.0, "depth_first": False},
    {"goal_weight": 2.0, "depth_first": False},
    {"goal_weight": 0.5, "depth_first": False},
]

# Searing Spotlights: the avoidance settings expert_episode tries in turn (a spotlight sometimes corners the agent).
# Each first heads straight for a target it has been held off for 10 steps; the same settings without that are the
# last resort, so no layout fails that the evading expert alone would finish (the episode may then be long).
_EVASION: list[dict] = [
    {"margin": 2.0, "lookahead": 2, "room": 5.0},
    {"margin": 3.0, "lookahead": 6, "room": 20.0},
    {"margin": 4.0, "lookahead": 0, "room": 0.0},
    {"margin": 6.0, "lookahead": 8, "room": 15.0},
]
AVOIDANCE_SETTINGS: list[dict] = [*_EVASION, *({**kw, "patience": None} for kw in _EVASION)]

EXPERTS = {
    "mortar-mayhem": MortarMayhemExpert,
    "mystery-path": MysteryPathExpert,
    "searing-spotlights": SearingSpotlightsExpert,
}

__all__ = ["AVOIDANCE_SETTINGS", "EXPERTS", "EXPLORATION_ORDERS", "MortarMayhemExpert", "MysteryPathExpert", "SearingSpotlightsExpert", "turn_towards"]
