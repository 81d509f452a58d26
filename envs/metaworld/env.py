"""One Meta-World v3 task as a gymnasium env with fresh object and goal positions at every reset.

Meta-World's own constructors either freeze one goal per env (``*-goal-observable``) or draw from 50
pre-sampled goals (``Meta-World/MT1``), and they ignore ``reset(seed=...)``. Here the task class is built
directly with the goal in the observation (as in MT1) and ``seeded_rand_vec`` on, so every reset draws new
positions from the env's own ``np_random``; ``reset(seed=s)`` re-seeds that generator, which makes an episode a
pure function of its seed (checked bit-for-bit in the tests, whatever ran in the env before).

Examples:
    >>> env = make_env("push-v3", seed=0)
    >>> obs, info = env.reset(seed=episode_seed(0, "push-v3", 3))
    >>> obs.shape, obs.dtype
    ((39,), dtype('float32'))
"""

from __future__ import annotations

import warnings
import zlib
from typing import Any, Literal

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv
from metaworld.env_dict import ALL_V3_ENVIRONMENTS

from envs.metaworld.benchmarks import canonical_task

MAX_EPISODE_STEPS = 200
"""Episode horizon used throughout (the thesis caps demonstrations and evaluation at 200 steps)."""

OBS_DIM = 39
ACTION_DIM = 4

ENV_ID = "longhorizon/MetaWorld-v3"

Purpose = Literal["demo", "eval"]
_PURPOSE_CODE = {"demo": 0, "eval": 1}


def episode_seed(seed: int, task: str, episode: int, purpose: Purpose = "eval") -> int:
    """Seed of one episode, a pure function of ``(seed, task, episode, purpose)``.

    Demonstrations and evaluation use different ``purpose`` so a run never evaluates on its training goals.

    Args:
        seed: the run's base seed.
        task: Meta-World task name.
        episode: episode (or demonstration attempt) index.
        purpose: ``"demo"`` or ``"eval"``.

    Returns:
        A 32-bit non-negative seed.
    """
    entropy = [int(seed) & 0xFFFFFFFF, zlib.crc32(task.encode()), int(episode), _PURPOSE_CODE[purpose]]
    return int(np.random.SeedSequence(entropy).generate_state(1)[0])


def quiet_metaworld_warnings() -> None:
    """Silence the scripted policies' per-step "Constant(s) may be too high" warnings (actions are clipped anyway)."""
    warnings.filterwarnings("ignore", message=r"Constant\(s\) may be too high")


class MetaWorldEnv(gym.Env):
    """A Meta-World v3 task with randomised object/goal positions at every reset (MT1-style, goal observed).

    Observations are float32 (39,), actions float32 (4,) in [-1, 1] (Meta-World clips them itself too).
    ``truncated`` is True at exactly ``max_episode_steps``; Meta-World's own 500-step horizon is replaced by
    ours so it neither cuts earlier nor raises past it. ``terminated`` is always False: success is reported
    in ``info["success"]`` (a bool) and the caller decides whether to stop.

    Args:
        task: Meta-World v3 name (``-v3`` may be left off).
        seed: seed of the position generator; ``reset(seed=...)`` replaces it.
        max_episode_steps: horizon.
    """

    metadata = {"render_modes": []}

    def __init__(self, *, task: str, seed: int | None = None, max_episode_steps: int = MAX_EPISODE_STEPS) -> None:
        self.task = canonical_task(task)
        self.max_episode_steps = int(max_episode_steps)
        env = ALL_V3_ENVIRONMENTS[self.task]()
        env._partially_observable = False  # goal position in obs[36:39], as in MT1
        if "sawyer_observation_space" in env.__dict__:
            del env.sawyer_observation_space  # cached_property: recompute for the new observability
        env._freeze_rand_vec = False
        env.seeded_rand_vec = True  # draw positions from env.np_random, not the global numpy generator
        env._set_task_called = True
        env.max_path_length = self.max_episode_steps
        self._env = env
        space = env.sawyer_observation_space
        self.observation_space = gym.spaces.Box(
            space.low.astype(np.float32), space.high.astype(np.float32), dtype=np.float32
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(ACTION_DIM,), dtype=np.float32)
        if seed is not None:
            env.seed(int(seed))

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Start an episode with fresh positions; ``seed`` (if given) re-seeds the position generator."""
        super().reset(seed=seed)
        if seed is not None:
            self._env.seed(int(seed))
            self.action_space.seed(int(seed))
        # Clear solver warm-starts and contacts so an episode does not depend on the one before it.
        mujoco.mj_resetData(self._env.model, self._env.data)
        obs, info = _reset_settling_once(self._env)
        return obs.astype(np.float32), info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Step the simulator; see the class docstring for the meaning of the flags."""
        obs, reward, _, truncated, info = self._env.step(np.asarray(action, dtype=np.float64))
        info["success"] = bool(info["success"])
        return obs.astype(np.float32), float(reward), False, bool(truncated), info

    def close(self) -> None:
        self._env.close()

    def __reduce__(self) -> tuple:
        # MuJoCo state does not pickle; a copy is a fresh simulator of the same task (call reset(seed=...)).
        return (_rebuild, (self.task, self.max_episode_steps))


def _reset_settling_once(env: Any) -> tuple[np.ndarray, dict]:
    """``SawyerXYZEnv.reset`` (Meta-World 3.1), with its first ``reset_model`` call's hand settling skipped.

    Meta-World's reset runs ``reset_model`` twice: once itself, then again inside gymnasium's ``MujocoEnv.reset``
    after ``mj_resetData`` has thrown the simulator state of the first away. Each call draws the episode's random
    positions and settles the hand for 50 simulator steps; only the second call's state is kept, but the first
    call's draws move the random generator, so it must still run. Its settling is most of a reset (about 12 of
    23 ms on a core) and is skipped here; the episodes are bit-identical (checked over every v3 task in the tests).
    """
    def settle_nothing(*args: Any, **kwargs: Any) -> None:
        # What the rest of the first reset_model reads (frames of bodies, the hand's position) without the steps.
        mujoco.mj_forward(env.model, env.data)
        env.init_tcp = env.tcp_center

    env.curr_path_length = 0
    env._reset_hand = settle_nothing
    try:
        env.reset_model()
    finally:
        del env._reset_hand
    obs, info = MujocoEnv.reset(env)
    env._prev_obs = obs[:18].copy()
    obs[18:36] = env._prev_obs
    return obs.astype(np.float64), info


def _rebuild(task: str, max_episode_steps: int) -> MetaWorldEnv:
    return MetaWorldEnv(task=task, max_episode_steps=max_episode_steps)


def make_env(task: str, seed: int, *, max_episode_steps: int = MAX_EPISODE_STEPS) -> MetaWorldEnv:
    """Build one Meta-World task env with positions randomised at every reset.

    Args:
        task: Meta-World v3 task name.
        seed: seed of the position generator (per-episode seeds via ``reset(seed=episode_seed(...))``).
        max_episode_steps: horizon (``truncated`` at this step).

    Returns:
        A :class:`MetaWorldEnv`, also available as ``gym.make("longhorizon/MetaWorld-v3", task=..., seed=...)``.
    """
    return MetaWorldEnv(task=task, seed=seed, max_episode_steps=max_episode_steps)


if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point=MetaWorldEnv, max_episode_steps=None)
