"""Memory Gym (the real memory-gym 1.0.2): settings, frames, worker-process envs, experts and their pairs, a fit."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

if os.environ.get("CI", "").lower() in ("1", "true"):
    import memory_gym  # noqa: F401  (CI installs it: a broken install must fail here, not skip the module)
else:
    pytest.importorskip("memory_gym", reason="memory-gym is installed with `pip install --no-deps memory-gym==1.0.2`")

from envs.memorygym import (
    NUM_ACTIONS,
    TASKS,
    THESIS_SETTINGS,
    VARIANTS,
    LocalMemoryGymEnv,
    expert_episode,
    make_env,
    make_local_env,
    rollout_expert,
)
from envs.memorygym.common import to_image
from envs.memorygym.experts import SearingSpotlightsExpert

REPO = Path(__file__).resolve().parents[1]
SEEDS = range(20)
# Mortar Mayhem at smoke size: 2 commands shown one frame each, 3 steps to reach each tile (9 steps an episode).
MM_SMALL = {"command_count": [2], "command_show_duration": [1], "command_show_delay": [0],
            "explosion_delay": [3], "explosion_duration": [1]}
BODY = (250, 204, 153)  # Memory Gym's agent body colour


@pytest.fixture(scope="module")
def episodes():
    """The expert's episodes (and experts) of every task on SEEDS, at the thesis' settings."""
    return {task: [_with_expert(task, s) for s in SEEDS] for task in TASKS}


def _with_expert(task, seed):
    """expert_episode's episode, and the expert (its memory) of a rerun with the variant that succeeded."""
    episode = expert_episode(task, seed=seed)
    for kwargs in VARIANTS.get(task, [{}]):
        again, expert = rollout_expert(task, seed=episode.seed, **kwargs)
        if len(again) == len(episode) and (again.actions == episode.actions).all():
            return episode, expert
    raise AssertionError(f"{task} seed {seed}: no variant reproduces the episode")


def _replay(task, episode, **settings):
    """Yield (t, raw env state before step t) while replaying the episode's actions in a local env."""
    env = make_local_env(task, **settings)
    try:
        obs, _ = env.reset(seed=episode.seed)
        for t, action in enumerate(episode.actions):
            np.testing.assert_array_equal(obs, episode.observations[t])
            yield t, env.raw
            obs, *_ = env.step(int(action))
    finally:
        env.close()


def test_thesis_settings():
    assert THESIS_SETTINGS["mortar-mayhem"]["command_count"] == [10]
    assert THESIS_SETTINGS["mystery-path"] == {"show_origin": False, "show_goal": False}
    assert THESIS_SETTINGS["searing-spotlights"]["light_dim_off_duration"] == 6
    assert THESIS_SETTINGS["searing-spotlights"]["num_coins"] == [1]
    assert not THESIS_SETTINGS["searing-spotlights"]["agent_visible"]


def test_dataset_cache_key_hashes_the_settings_the_env_runs_with():
    """Equivalent ways of giving the settings share one cached dataset; a real change gets its own."""
    from memory.data.generation import cache_key

    def key(task, kw):
        return cache_key(task, n=10, seed=0, env_kwargs=kw)[0]

    assert key("mortar-mayhem", {}) == key("mortar-mayhem", {"command_count": [10]}) \
        == key("mortar-mayhem", {"frame_size": 84})
    assert key("mystery-path", {"frame_size": 42}) \
        == key("mystery-path", {"show_origin": False, "show_goal": False, "frame_size": 42})
    assert key("mortar-mayhem", {"command_count": [5]}) != key("mortar-mayhem", {})
    assert key("mortar-mayhem", {"frame_size": 42}) != key("mortar-mayhem", {})
    with pytest.raises(TypeError, match="command_cnt"):
        key("mortar-mayhem", {"command_cnt": [5]})


@pytest.mark.parametrize("task", TASKS)
def test_worker_env_steps_with_our_settings(task):
    env = make_env(task)
    try:
        obs, _ = env.reset(seed=0)
        assert obs.shape == (84, 84, 3) and obs.dtype == np.uint8 and env.observation_space.contains(obs)
        assert env.action_space.n == NUM_ACTIONS[task] == (9 if task == "searing-spotlights" else 4)
        assert env.max_steps == {"mortar-mayhem": 119, "mystery-path": 128, "searing-spotlights": 256}[task]
        pid = env.pid
        assert pid != os.getpid()
        for a in range(env.action_space.n):
            obs, *_ = env.step(a)
            assert obs.shape == (84, 84, 3)
        with pytest.raises(ValueError, match="not in"):
            env.step(env.action_space.n)
    finally:
        env.close()
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # the env's process is gone


def test_bad_task_setting_and_options_are_named():
    with pytest.raises(ValueError, match="'maze'.*mortar-mayhem"):
        make_env("maze")
    with pytest.raises(TypeError, match="'commands'.*command_count"):
        make_env("mortar-mayhem", commands=[3])
    env = make_local_env("mystery-path")
    try:
        with pytest.raises(ValueError, match="options"):
            env.reset(seed=0, options={"max_steps": 3})
        with pytest.raises(RuntimeError, match="one display per process"):
            LocalMemoryGymEnv("mystery-path")  # a second live env in this process
    finally:
        env.close()


def test_frames_are_images_row_major():
    """pygame surfaces are [x, y]; frames are [y, x]: the agent sprite and Searing Spotlights' top bar show where."""
    env = make_local_env("mystery-path")
    try:
        for seed in range(40):
            obs, _ = env.reset(seed=seed)
            x, y = (int(v) for v in env.raw.agent.grid_position)
            if x != y:
                break
        assert x != y
        cell = env.raw.tile_dim
        cy, cx = int(y * cell + cell / 2), int(x * cell + cell / 2)
        assert tuple(obs[cy, cx]) == BODY and tuple(obs[cx, cy]) != BODY
        import pygame

        np.testing.assert_array_equal(obs, to_image(pygame.surfarray.array3d(pygame.display.get_surface())))
    finally:
        env.close()
    env = make_local_env("searing-spotlights")
    try:
        obs, _ = env.reset(seed=0)
        assert (obs[:4, :40] == (0, 255, 0)).all()  # the health bar runs along the top rows
        assert not (obs[:40, :4] == (0, 255, 0)).all()
    finally:
        env.close()


def test_frame_size_42_is_the_block_mean_of_the_84_frame():
    """frame_size=42: each pixel the rounded mean of a 2x2 block of the full frame, in both env kinds; others
    refused."""
    actions = [3, 3, 1, 3, 0, 2, 3]
    frames = {}
    for size, make in ((84, make_local_env), (42, make_local_env), (42, make_env)):
        env = make("mystery-path", frame_size=size)
        try:
            assert env.observation_space.shape == (size, size, 3)
            run = [env.reset(seed=5)[0]]
            run += [env.step(a)[0] for a in actions]
        finally:
            env.close()
        frames.setdefault(size, []).append(np.stack(run))
    full, (local, remote) = frames[84][0], frames[42]
    assert local.shape == (len(actions) + 1, 42, 42, 3) and local.dtype == np.uint8
    expected = np.floor(full.reshape(-1, 42, 2, 42, 2, 3).astype(float).mean(axis=(2, 4)) + 0.5).astype(np.uint8)
    np.testing.assert_array_equal(local, expected)
    np.testing.assert_array_equal(remote, local)
    assert len({f.tobytes() for f in local}) > 1  # the agent moves in the small frames too
    with pytest.raises(ValueError, match="frame_size must be one of \\(84, 42\\), got 64"):
        make_env("mortar-mayhem", frame_size=64)
    assert "frame_size" not in make_env("mortar-mayhem", frame_size=84).settings  # the default: same cache key


def test_worker_env_matches_local_env_frame_for_frame():
    actions = np.random.default_rng(0).integers(0, 9, size=40)
    runs = []
    for make in (make_env, make_local_env):
        env = make("searing-spotlights")
        try:
            frames = [env.reset(seed=7)[0]]
            for a in actions:
                obs, _, terminated, truncated, _ = env.step(int(a))
                frames.append(obs)
                if terminated or truncated:
                    break
        finally:
            env.close()
        runs.append(np.stack(frames))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_memory_gym_1_0_2_runs_on_pygame_ce_alone():
    import importlib.metadata as md

    import pygame

    assert md.version("memory-gym") == "1.0.2"
    assert getattr(pygame, "IS_CE", False), "pygame must come from pygame-ce (what minigrid brings)"
    with pytest.raises(md.PackageNotFoundError):  # both ship the `pygame` module: never install them together
        md.version("pygame")


@pytest.mark.parametrize("task", TASKS)
def test_expert_succeeds_with_well_formed_pairs(task, episodes):
    for seed, (episode, _) in zip(SEEDS, episodes[task]):
        assert episode.success, f"{task} expert failed on seed {seed}"
        assert episode.seed == seed, f"{task} seed {seed}: no variant finished it, layout {episode.seed} replaced it"
        T = len(episode)
        assert episode.observations.shape == (T, 84, 84, 3) and episode.observations.dtype == np.uint8
        assert episode.actions.dtype == np.int64
        assert ((0 <= episode.actions) & (episode.actions < NUM_ACTIONS[task])).all()
        p, q = episode.pairs.T
        assert len(p) and ((0 <= p) & (p < q) & (q < T)).all()
        assert len(np.unique(episode.pairs, axis=0)) == len(episode.pairs)


def test_same_seed_same_episode():
    for task in TASKS:
        a, b = expert_episode(task, seed=3), expert_episode(task, seed=3)
        np.testing.assert_array_equal(a.observations, b.observations)
        np.testing.assert_array_equal(a.actions, b.actions)
        np.testing.assert_array_equal(a.pairs, b.pairs)
        c = expert_episode(task, seed=4)
        assert c.observations.shape != a.observations.shape or (c.observations != a.observations).any()


def test_mortar_mayhem_pairs_point_at_the_frame_that_showed_the_command(episodes):
    for episode, _ in episodes["mortar-mayhem"][:5]:
        assert len(episode) == 118  # thesis: 118 steps with 10 commands
        recall = {int(q): int(p) for p, q in episode.pairs}
        assert len(recall) == len(episode.pairs)  # one command recalled per step
        for t, raw in _replay("mortar-mayhem", episode):
            executing = not raw._command_visualization and not raw.arena.tiles_on
            assert (t in recall) == executing
            if executing:
                k = raw._current_command
                p = recall[t]
                assert raw._command_visualization_clone[p] == raw._commands[k]  # o_p showed command k ...
                assert p == 0 or raw._command_visualization_clone[p - 1] != raw._commands[k]  # ... first
                assert (episode.observations[p][30:54, 30:54] == 255).all(-1).any()  # the white arrow is drawn
    # Smaller settings: every command's execution steps point at the one frame that showed it.
    episode, _ = rollout_expert("mortar-mayhem", seed=5, env_kwargs=MM_SMALL)
    assert episode.success and len(episode) == 9
    np.testing.assert_array_equal(episode.pairs, [[0, 1], [0, 2], [0, 3], [0, 4], [1, 6], [1, 7], [1, 8]])


def test_mortar_mayhem_expert_waits_while_the_agent_cannot_know_the_display_has_ended():
    # With 2 or 3 commands per episode, the first step the agent can move shows the display's last blank, which
    # looks like the blank between two commands: after 2 commands the agent cannot know a third is not coming, so
    # the expert waits one step there (a NOOP recalling nothing); after 3 (the most allowed) it walks at once.
    settings = {"command_count": [2, 3]}
    counts = set()
    for seed in range(12):
        episode, _ = rollout_expert("mortar-mayhem", seed=seed, env_kwargs=settings)
        assert episode.success, f"seed {seed}"
        n = (len(episode) + 2) // 12  # 4 frames shown and 8 steps executed per command, less 2
        counts.add(n)
        first = 4 * n - 1  # the first step whose action moves the agent
        for t, raw in _replay("mortar-mayhem", episode, **settings):
            if t == first:
                assert not raw._command_visualization  # the agent could move here
        recall_from = int(episode.pairs[:, 1].min())
        if n == 2:
            assert episode.actions[first] == 0 and recall_from == first + 1
        else:
            assert recall_from == first
        # Every command's steps recall the frame that first showed it.
        assert sorted(set(int(p) for p in episode.pairs[:, 0])) == [4 * k for k in range(n)]
    assert counts == {2, 3}


def test_mystery_path_expert_explores_with_what_it_has_seen(episodes):
    falls, lengths, path_lengths = [], [], []
    for episode, expert in episodes["mystery-path"]:
        on, off = {expert.origin}, set()
        last_fall = None
        positions = []
        for t, raw in _replay("mystery-path", episode):
            cell = tuple(int(v) for v in raw.agent.grid_position)
            positions.append(cell)
            if t == 0:
                path_lengths.append(len(raw.mystery_path.path))
                continue
            if raw.is_off_path:  # the frame shows the red cross: the agent found an off-path cell
                assert cell not in on and cell not in off, "stepped onto a cell already known"
                assert positions[t - 1] in on  # from a known cell
                off.add(cell)
                last_fall = t
            else:
                on.add(cell)
            if cell != positions[t - 1] and not raw.is_off_path and positions[t - 1] not in off:
                assert positions[t - 1] in on  # every move starts from a cell known to be on the path
        falls.append(len(off))
        lengths.append(len(episode))
        assert last_fall is None or expert.falls >= 1
    assert sum(f > 0 for f in falls) >= len(falls) // 2  # it steps off the hidden path on most layouts
    assert np.mean(lengths) > np.mean(path_lengths) + 10  # exploring, not walking the hidden path straight
    assert 25 < np.mean(lengths) < 70  # thesis: 43 on average


def test_mystery_path_expert_only_sees_what_the_agent_sees():
    """Two layouts that agree on everything observed so far get the same next action."""
    episode, _ = rollout_expert("mystery-path", seed=1)
    # Replay the same observations' positions in a fresh expert whose env hides the path behind a sentinel.
    env = make_local_env("mystery-path")
    try:
        env.reset(seed=1)

        class Hidden:
            def __getattr__(self, name):
                raise AssertionError(f"the expert read the hidden path ({name})")

        from envs.memorygym.experts import MysteryPathExpert

        shadow = MysteryPathExpert(env)
        real_path = env.raw.mystery_path
        for t, action in enumerate(episode.actions):
            env.raw.mystery_path = Hidden()
            assert shadow.act() == action, f"step {t}"
            env.raw.mystery_path = real_path
            env.step(int(action))
            env.raw.mystery_path = Hidden()
            shadow.observe()
            env.raw.mystery_path = real_path
    finally:
        env.close()


def test_mystery_path_pairs_point_at_adjacent_cells(episodes):
    for episode, _ in episodes["mystery-path"][:5]:
        cells = [tuple(int(v) for v in raw.agent.grid_position) for _, raw in _replay("mystery-path", episode)]
        expected = {(p, q) for q in range(len(cells)) for p in range(q)
                    if abs(cells[p][0] - cells[q][0]) + abs(cells[p][1] - cells[q][1]) == 1}
        assert {tuple(map(int, pq)) for pq in episode.pairs} == expected


def test_searing_spotlights_pairs_and_avoidance(episodes):
    for episode, _ in episodes["searing-spotlights"]:
        T = len(episode)
        assert {tuple(map(int, pq)) for pq in episode.pairs} == {(p, q) for q in range(T) for p in range(q)}
    lengths = [len(e) for e, _ in episodes["searing-spotlights"]]
    assert 15 < np.mean(lengths) < 50  # thesis: 30 on average

    class Straight(SearingSpotlightsExpert):
        """The same walk to coin and exit with no regard for the spotlights."""

        def act(self):
            tx, ty = self._target()
            return min(range(9), key=lambda a: (np.hypot(*np.subtract(self._moved(a), (tx, ty))), a))

    # Layouts where walking straight runs into spotlights (found over seeds 0-99).
    hits, straight_hits, detours = 0, 0, 0
    for seed in (41, 68, 74):
        episode, expert = _with_expert("searing-spotlights", seed)
        assert episode.success and episode.seed == seed
        hits += expert.hits
        env = make_local_env("searing-spotlights")
        try:
            env.reset(seed=seed)
            walker = Straight(env)
            for t in range(env.max_steps):
                a = walker.act()
                detours += int(t < len(episode) and a != episode.actions[t])
                _, _, terminated, truncated, _ = env.step(a)
                walker.observe()
                if terminated or truncated:
                    break
            straight_hits += walker.hits
        finally:
            env.close()
    assert detours > 0 and hits < straight_hits, (hits, straight_hits, detours)


@pytest.fixture(scope="module")
def fit_env(tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")  # one dataset per task, shared by both methods
    return {**os.environ, "LONGHORIZON_CACHE": str(cache), "PYTHONPATH": str(REPO)}


# Searing Spotlights' AttentionTuner run uses the thesis' split loss: 4 heads, the pairs spread across them.
SPLIT = ["--set", "model.n_heads=4", "--set", "tuner.heads=split"]


@pytest.mark.parametrize("method", ["attention-tuner", "vanilla"])
@pytest.mark.parametrize("task", TASKS)
def test_fit_smoke_runs_end_to_end(task, method, fit_env, tmp_path):
    run = tmp_path / "run"
    extra = SPLIT if (task, method) == ("searing-spotlights", "attention-tuner") else []
    out = subprocess.run(
        [sys.executable, "-m", "memory.fit", "--task", task, "--method", method, "--preset", "smoke",
         "--run-dir", str(run), "--set", "data.workers=0", *extra],
        env=fit_env, cwd=REPO, capture_output=True, text=True, timeout=600, check=False,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    metrics = json.loads((run / "metrics.json").read_text())
    settings = metrics["settings"]
    assert metrics["eval"]["trials"] == 16 and 0.0 <= metrics["success_rate"] <= 1.0
    assert settings["model"]["kind"] == "nature"
    assert settings["model"]["num_actions"] == (9 if task == "searing-spotlights" else 4)
    assert settings["method"] == method and settings["lam"] == (10.0 if method == "attention-tuner" else 0.0)
    if task == "mortar-mayhem":
        assert settings["env_kwargs"]["command_count"] == [2] and settings["max_length"] == 9
    if extra:
        assert settings["model"]["n_heads"] == 4
        config = (run / "config.yaml").read_text()
        assert "heads: split" in config
    logged = (run / "logs" / "csv" / "metrics.csv").read_text().splitlines()[0]
    assert "loss/memory" in logged and "val/acc" in logged
    assert (run / "attention.png").stat().st_size > 1000


def test_missing_memory_gym_names_the_install_command(monkeypatch):
    from envs.memorygym.common import _env_class

    for mod in [m for m in sys.modules if m == "memory_gym" or m.startswith("memory_gym.")]:
        monkeypatch.delitem(sys.modules, mod)
    monkeypatch.setitem(sys.modules, "memory_gym", None)  # import memory_gym now raises ModuleNotFoundError
    with pytest.raises(ModuleNotFoundError, match=r"pip install --no-deps memory-gym==1\.0\.2"):
        _env_class("mortar-mayhem")
