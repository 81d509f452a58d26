"""LTMB on Minigrid: registration, gymnasium checks, seeding, pickling, experts and their memory dependency pairs."""

from __future__ import annotations

import pickle

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from minigrid.core.actions import Actions

from envs.ltmb import (
    ENV_IDS,
    OBJECTS,
    TASKS,
    Episode,
    env_kwarg_names,
    expert_episode,
    make_env,
    render_observation,
)
from envs.ltmb.common import object_at, view_shows

LEFT, RIGHT, FORWARD, TOGGLE = int(Actions.left), int(Actions.right), int(Actions.forward), int(Actions.toggle)
SMOKE = {"hallway": {"length": 6}, "ordering": {"length": 8}, "counting": {"length": 8, "test_room_prob": 0.5}}


def _replay(task: str, episode: Episode, *, seed: int, upto: int | None = None):
    """Re-run an episode's actions in a fresh env and return it (for reading the env's hidden state)."""
    env = make_env(task, **episode.env_kwargs)
    obs, _ = env.reset(seed=seed)
    for t, action in enumerate(episode.actions[:upto]):
        np.testing.assert_array_equal(obs, episode.observations[t])
        obs, *_ = env.step(int(action))
    return env


LTMB_IDS = sorted(env_id for env_id in gymnasium.registry if env_id.startswith("LTMB/"))


def test_every_task_is_registered() -> None:
    assert sorted(ENV_IDS.values()) == LTMB_IDS == ["LTMB/Counting-v0", "LTMB/Hallway-v0", "LTMB/Ordering-v0"]


@pytest.mark.parametrize("env_id", LTMB_IDS)
def test_registered_env_passes_check_env(env_id: str) -> None:
    env = gymnasium.make(env_id)
    # The render check would open a "human" pygame window for every declared mode; rgb_array is tested below.
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"image", "direction", "mission"} and obs["image"].shape == (7, 7, 3)
    assert env.action_space == gymnasium.spaces.Discrete(7)
    env.close()


def test_make_env_rejects_unknown_task_and_kwarg() -> None:
    with pytest.raises(ValueError, match="'maze'.*hallway.*ordering.*counting"):
        make_env("maze")
    with pytest.raises(TypeError, match="'size'.*length"):
        make_env("hallway", size=9)
    assert "test_room_prob" in env_kwarg_names("counting")
    with pytest.raises(ValueError, match="options"):
        make_env("ordering").reset(seed=0, options={"length": 3})


@pytest.mark.parametrize("task", TASKS)
def test_make_env_gives_image_observations(task: str) -> None:
    env = make_env(task)
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.uint8 and obs.shape == (7, 7, 3)
    assert env.observation_space.contains(obs)


@pytest.mark.parametrize("task", TASKS)
def test_same_seed_same_episode_different_seed_differs(task: str) -> None:
    a, b = expert_episode(task, seed=11), expert_episode(task, seed=11)
    np.testing.assert_array_equal(a.observations, b.observations)
    np.testing.assert_array_equal(a.actions, b.actions)
    np.testing.assert_array_equal(a.pairs, b.pairs)
    others = [expert_episode(task, seed=s) for s in (12, 13)]
    assert any(o.observations.shape != a.observations.shape or (o.observations != a.observations).any() for o in others)
    # Random (non-expert) actions replay identically too: no randomness outside self.np_random.
    actions = np.random.default_rng(0).integers(0, 7, size=40)
    runs = []
    for _ in range(2):
        env = make_env(task, **SMOKE[task])
        frames = [env.reset(seed=5)[0]]
        for action in actions:
            obs, _, terminated, truncated, _ = env.step(int(action))
            frames.append(obs)
            if terminated or truncated:
                break
        runs.append(np.stack(frames))
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.parametrize("task", TASKS)
def test_pickle_round_trip_continues_identically(task: str) -> None:
    episode = expert_episode(task, seed=2, env_kwargs=SMOKE[task])
    env = make_env(task, **SMOKE[task])
    env.reset(seed=2)
    half = len(episode) // 2
    for action in episode.actions[:half]:
        env.step(int(action))
    clone = pickle.loads(pickle.dumps(env))
    for action in episode.actions[half:]:
        out_a, out_b = env.step(int(action)), clone.step(int(action))
        np.testing.assert_array_equal(out_a[0], out_b[0])
        assert out_a[1:4] == out_b[1:4]
    assert out_a[4]["success"] and out_b[4]["success"]


@pytest.mark.parametrize("task", TASKS)
def test_expert_succeeds_and_pairs_are_well_formed(task: str) -> None:
    for seed in range(50):
        episode = expert_episode(task, seed=seed)
        assert episode.success, f"{task} expert failed on seed {seed}"
        T = len(episode)
        assert episode.observations.dtype == np.uint8 and episode.observations.shape == (T, 7, 7, 3)
        assert episode.actions.dtype == np.int64 and episode.actions.shape == (T,)
        assert episode.pairs.dtype == np.int64 and episode.pairs.ndim == 2 and episode.pairs.shape[1] == 2
        p, q = episode.pairs.T
        assert ((0 <= p) & (p <= q) & (q < T)).all()
        assert T < episode.env_kwargs["max_steps"]
        assert len(np.unique(episode.pairs, axis=0)) == len(episode.pairs)


def test_hallway_pairs_point_at_the_start_room_object() -> None:
    for seed in range(20):
        episode = expert_episode("hallway", seed=seed)
        env = make_env("hallway")
        env.reset(seed=seed)
        target, hall = env.unwrapped.target, env.unwrapped.target_hall
        assert not view_shows(episode.observations[0], target)  # facing the corridor, the start room is behind
        assert set(episode.pairs[:, 0]) == {1}
        assert view_shows(episode.observations[1], target)
        decisions = episode.pairs[:, 1]
        assert len(decisions) == hall + 1  # one decision beside each hall up to the right one
        for q in decisions:
            obs, action = episode.observations[q], episode.actions[q]
            side_objects = {LEFT: object_at(obs, 1, 6), RIGHT: object_at(obs, 5, 6)}
            if q == decisions[-1]:
                assert action in (LEFT, RIGHT) and side_objects[int(action)] == target
            else:
                assert action == FORWARD and target not in side_objects.values()
            # The decision view holds at most the hall copy of the target, never the start-room original.
            type_idx, color_idx = episode.observations[1][2, 5, :2]
            matches = (obs[..., 0] == type_idx) & (obs[..., 1] == color_idx)
            assert matches.sum() <= 1


def test_ordering_pairs_point_at_first_sightings() -> None:
    for seed in range(20):
        episode = expert_episode("ordering", seed=seed)
        obs = episode.observations
        assert len(episode) == 18 + 50
        for t in range(18):  # one new object in front of the agent per step
            assert object_at(obs[t], 3, 4) is not None and object_at(obs[t], 2, 4) is None
        assert len({object_at(obs[t], 3, 4) for t in range(18)}) == len(OBJECTS)
        qs, counts = np.unique(episode.pairs[:, 1], return_counts=True)
        np.testing.assert_array_equal(qs, np.arange(18, len(episode)))
        assert (counts == 2).all()
        for q in qs:
            left, right = object_at(obs[q], 2, 4), object_at(obs[q], 4, 4)
            assert object_at(obs[q], 3, 4) is None  # the query view shows nothing about the order
            ps = episode.pairs[episode.pairs[:, 1] == q, 0]
            first = {}
            for p in ps:
                shown = object_at(obs[p], 3, 4)
                assert shown in (left, right)
                assert not any(view_shows(obs[t], shown) for t in range(p))  # p is the first sighting
                first[shown] = p
            assert set(first) == {left, right}
            assert episode.actions[q] == (LEFT if first[left] < first[right] else RIGHT)


def test_counting_pairs_match_gallery_appearances_and_parity() -> None:
    checked_queries = 0
    for seed in range(20):
        episode = expert_episode("counting", seed=seed)
        env = make_env("counting")
        env.reset(seed=seed)
        gallery_starts: list[int] = []
        last_room = -1
        for t, action in enumerate(episode.actions):
            state = env.unwrapped
            if state.room_index != last_room:  # first step in a new room: the whole room is in view
                last_room = state.room_index
                if not state.is_test_room:
                    gallery_starts.append(t)
                else:
                    query = state.query
                    ps = sorted(episode.pairs[episode.pairs[:, 1] == t, 0].tolist())
                    appearances = [s for s in gallery_starts if view_shows(episode.observations[s], query)]
                    assert ps == appearances
                    assert len(ps) == state.counts[query]
                    assert object_at(episode.observations[t], 3, 4) == query
                    assert action == (LEFT if len(ps) % 2 == 0 else RIGHT)
                    checked_queries += 1
            env.step(int(action))
        assert set(episode.pairs[:, 1]) <= {q for q in range(len(episode))}
    assert checked_queries > 20


def _first_failure_rollout(task: str, seed: int, wrong: list[int]) -> tuple[float, bool, bool]:
    """Follow the expert up to its first memory decision, then play ``wrong`` instead."""
    episode = expert_episode(task, seed=seed)
    q = int(episode.pairs[0, 1])
    env = _replay(task, episode, seed=seed, upto=q)
    for action in wrong:
        _, reward, terminated, truncated, info = env.step(action)
        if terminated:
            break
    return reward, terminated, info.get("success", True)


def test_wrong_choices_end_the_episode_in_failure() -> None:
    # Hallway: a seed whose target is not the first hall; enter the first hall's north door instead.
    seed = next(s for s in range(100) if _hall(s) > 0)
    assert _first_failure_rollout("hallway", seed, [LEFT, TOGGLE, FORWARD]) == (0.0, True, False)
    # Ordering: answer the first query the other way.
    episode = expert_episode("ordering", seed=0)
    wrong = RIGHT if episode.actions[18] == LEFT else LEFT
    assert _first_failure_rollout("ordering", 0, [wrong]) == (0.0, True, False)
    # Ordering: an action that is not a pick is a wrong answer too.
    assert _first_failure_rollout("ordering", 0, [FORWARD]) == (0.0, True, False)
    # Counting: take the other door at the first test room.
    episode = expert_episode("counting", seed=0)
    q = int(episode.pairs[0, 1])
    mirror = {LEFT: RIGHT, RIGHT: LEFT}
    wrong_path = [mirror.get(int(a), int(a)) for a in episode.actions[q : q + 7]]
    assert _first_failure_rollout("counting", 0, wrong_path) == (0.0, True, False)


def _hall(seed: int) -> int:
    env = make_env("hallway")
    env.reset(seed=seed)
    return env.unwrapped.target_hall


@pytest.mark.parametrize("task", TASKS)
def test_render_and_render_observation(task: str) -> None:
    env = make_env(task, render_mode="rgb_array", tile_size=8, **SMOKE[task])
    obs, _ = env.reset(seed=1)
    frame = env.render()
    base = env.unwrapped
    assert frame.dtype == np.uint8 and frame.shape == (base.height * 8, base.width * 8, 3)
    episode = expert_episode(task, seed=1, env_kwargs=SMOKE[task])
    for action in episode.actions[:5]:
        np.testing.assert_array_equal(render_observation(obs, tile_size=8), base.get_pov_render(8))
        obs, *_ = env.step(int(action))
    assert render_observation(obs).shape == (224, 224, 3)
    with pytest.raises(ValueError, match="7, 7, 3"):
        render_observation(np.zeros((5, 5, 3), np.uint8))


def test_gymnasium_make_in_a_fresh_interpreter():
    """Gymnasium 1.x has no plugin entry points: ``module:id`` imports the registering module first."""
    import subprocess
    import sys

    code = ("import gymnasium; e = gymnasium.make('envs.ltmb:LTMB/Hallway-v0'); e.reset(seed=0); "
            "print(type(e.unwrapped).__name__, e.unwrapped.length)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["HallwayEnv", "30"]  # the thesis' hall length
