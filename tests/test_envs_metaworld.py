"""Meta-World side of the lifelong package: real simulators and scripted experts at smoke sizes."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import torch

from envs.metaworld import (
    BENCHMARK_NAMES,
    TASK_NAMES,
    EvalPool,
    ScriptedExpertPolicy,
    UnknownNameError,
    bucket_indices,
    cache,
    collect_demonstrations,
    demo_stats,
    episode_seed,
    evaluate,
    get_benchmark,
    make_env,
    merge_shards,
)

CW10 = (
    "hammer-v3", "push-wall-v3", "faucet-close-v3", "push-back-v3", "stick-pull-v3",
    "handle-press-side-v3", "push-v3", "shelf-place-v3", "window-close-v3", "peg-unplug-side-v3",
)
FAST = ("handle-press-side-v3", "faucet-close-v3")  # short expert trajectories, quick to simulate


def _counts(bench, n=100):
    """counts[task][bucket] = number of that task's demonstrations in the bucket; plus the indices used."""
    counts = np.zeros((len(bench.tasks), len(bench.buckets)), dtype=int)
    used = {t: [] for t in range(len(bench.tasks))}
    for b, bucket in enumerate(bench.buckets):
        for part in bucket.parts:
            idx = bucket_indices(part, n)
            counts[part.task, b] += len(idx)
            used[part.task].extend(idx)
    return counts, used


# --- benchmarks -------------------------------------------------------------------------------------------


def test_cw10_order_and_hard_boundaries():
    bench = get_benchmark("cw10")
    assert bench.tasks == CW10
    assert [b.tasks for b in bench.buckets] == [(i,) for i in range(10)]
    assert bench.hard_boundaries
    assert set(BENCHMARK_NAMES) >= {"cw10", "cw20", "bb10", "custom"}


def test_cw20_is_cw10_twice_with_the_same_one_hot():
    bench = get_benchmark("cw20")
    assert bench.tasks == CW10  # 10 unique tasks: one-hot dim 10 for both passes
    assert len(bench.buckets) == 20
    assert [b.tasks[0] for b in bench.buckets] == list(range(10)) * 2
    assert bench.hard_boundaries
    counts, _ = _counts(bench)
    assert (counts.sum(axis=1) == 200).all()  # every demo seen once per pass


def test_bb10_buckets_split_each_task_evenly_over_its_neighbours():
    bench = get_benchmark("bb10")
    assert bench.tasks == CW10 and len(bench.buckets) == 10 and not bench.hard_boundaries
    counts, used = _counts(bench)
    assert counts[0, :2].tolist() == [50, 50] and counts[0, 2:].sum() == 0
    assert counts[9, 8:].tolist() == [50, 50] and counts[9, :8].sum() == 0
    for t in range(1, 9):
        assert counts[t, t - 1 : t + 2].tolist() == [34, 33, 33]
        assert counts[t].sum() == 100
    for t, idx in used.items():  # every demonstration exactly once
        assert sorted(idx) == list(range(100)), t
    assert [b.tasks for b in bench.buckets[:2]] == [(0, 1), (0, 1, 2)]
    assert bench.buckets[9].tasks == (8, 9)


@pytest.mark.parametrize("n", [1, 2, 3, 7, 10, 99])
def test_bucket_parts_partition_any_n(n):
    counts, used = _counts(get_benchmark("bb10"), n)
    for t, idx in used.items():
        assert sorted(idx) == list(range(n))
        row = counts[t][counts[t] > 0] if n >= 3 else counts[t]
        assert row.max() - row[row > 0].min() <= 1


def test_custom_benchmark_and_unknown_names():
    bench = get_benchmark("custom", "hammer,push-v3,hammer-v3")
    assert bench.tasks == ("hammer-v3", "push-v3")
    assert [b.tasks for b in bench.buckets] == [(0,), (1,), (0,)]
    assert get_benchmark("custom", ["reach-v3"]).tasks == ("reach-v3",)
    with pytest.raises(UnknownNameError, match=r"'cw11'.*cw10, cw20, bb10, custom"):
        get_benchmark("cw11")
    with pytest.raises(UnknownNameError, match=r"'pushh'.*hammer-v3") as err:
        get_benchmark("custom", "hammer,pushh")
    assert isinstance(err.value, ValueError) and set(err.value.accepted) == set(TASK_NAMES)
    with pytest.raises(ValueError):
        get_benchmark("custom")
    assert len(TASK_NAMES) == 50


# --- env --------------------------------------------------------------------------------------------------


def test_env_randomises_every_reset_and_replays_from_a_seed():
    env = make_env("push-v3", seed=0)
    first, _ = env.reset()
    second, _ = env.reset()
    assert first.shape == (39,) and first.dtype == np.float32 and env.action_space.shape == (4,)
    assert not np.allclose(first[36:], second[36:])  # goal moved
    assert not np.allclose(first[4:7], second[4:7])  # object moved
    s = episode_seed(0, "push-v3", 5)
    a = np.tile(np.array([0.5, -0.3, 0.2, 1.0], dtype=np.float32), (30, 1))

    def rollout(e):
        obs = [e.reset(seed=s)[0]]
        obs += [e.step(x)[0] for x in a]
        return np.stack(obs)

    other = make_env("push-v3", seed=123)
    other.reset()
    other.step(-a[0])
    assert np.array_equal(rollout(env), rollout(other))  # an episode depends on its seed only
    assert episode_seed(0, "push-v3", 5, "demo") != s


def test_env_passes_check_env_and_pickles():
    import pickle

    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    env = gym.make("longhorizon/MetaWorld-v3", task="window-close", seed=0).unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # unbounded Box warnings: Meta-World's observation bounds are inf
        check_env(env, skip_render_check=True)
    copy = pickle.loads(pickle.dumps(env))
    s = episode_seed(1, "window-close-v3", 0)
    np.testing.assert_array_equal(copy.reset(seed=s)[0], env.reset(seed=s)[0])


def test_env_truncates_at_200_not_earlier():
    env = make_env("faucet-close-v3", seed=0)
    env.reset(seed=1)
    flags = [env.step(np.zeros(4, np.float32))[2:4] for _ in range(200)]
    assert not any(t for t, _ in flags)
    assert [tr for _, tr in flags].index(True) == 199


# --- demonstrations ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def demo_root(tmp_path_factory):
    return tmp_path_factory.mktemp("demos")


def test_demonstrations_are_successful_and_consistent(demo_root):
    task = FAST[0]
    td = collect_demonstrations(task, n=3, seed=0, workers=1, cache_dir=demo_root, progress=False)
    assert td["observation"].shape[1:] == (39,) and td["observation"].dtype == torch.float32
    assert td["action"].shape[1:] == (4,) and td["action"].dtype == torch.float32
    for key in ("timestep", "trajectory", "length", "attempt"):
        assert td[key].dtype == torch.int64
    assert td["trajectory"].unique().tolist() == [0, 1, 2]
    env = make_env(task, seed=0)
    for i in range(3):
        traj = td[td["trajectory"] == i]
        length = len(traj)
        assert 1 <= length <= 200
        assert traj["timestep"].tolist() == list(range(length))
        assert (traj["length"] == length).all() and (traj["attempt"] == traj["attempt"][0]).all()
        # Replaying the stored raw actions from the attempt's seed succeeds exactly at the last step.
        obs, _ = env.reset(seed=episode_seed(0, task, int(traj["attempt"][0]), "demo"))
        successes = []
        for j in range(length):
            np.testing.assert_array_equal(obs, traj["observation"][j].numpy())
            obs, _, _, _, info = env.step(traj["action"][j].numpy())
            successes.append(info["success"])
        assert successes[-1] and not any(successes[:-1])
    stats = demo_stats(td)
    assert stats["successes"] == 3 and stats["attempts"] >= 3
    assert stats["max_length"] == int(td["length"].max())


def test_demonstrations_same_for_any_worker_count(demo_root, tmp_path):
    one = collect_demonstrations(FAST[0], n=3, seed=0, workers=1, cache_dir=demo_root, progress=False)
    two = collect_demonstrations(FAST[0], n=3, seed=0, workers=2, cache_dir=tmp_path, progress=False)
    assert (one == two).all()
    other_seed = collect_demonstrations(FAST[0], n=3, seed=1, workers=1, cache_dir=tmp_path, progress=False)
    assert not torch.equal(one["observation"][:5], other_seed["observation"][:5])


def _entry(root, task, n=2, seed=0):
    return cache.entry_dir(root, cache.cache_key(task=task, n=n, max_steps=200, seed=seed))


@pytest.mark.parametrize("damage", ["truncate", "flip", "manifest", "stale", "missing"])
def test_corrupt_cache_is_detected_and_rebuilt(tmp_path, damage):
    task = FAST[1]
    kw = dict(n=2, seed=0, workers=1, cache_dir=tmp_path, progress=False)
    fresh = collect_demonstrations(task, **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a valid hit must not warn
        hit = collect_demonstrations(task, **kw)
    assert (hit == fresh).all()
    path = _entry(tmp_path, task)
    obs_file = path / "observation.memmap"
    if damage == "truncate":
        obs_file.write_bytes(obs_file.read_bytes()[:100])
    elif damage == "flip":
        data = bytearray(obs_file.read_bytes())
        data[7] ^= 0xFF
        obs_file.write_bytes(bytes(data))
    elif damage == "manifest":
        (path / "manifest.json").write_text("{not json")
    elif damage == "stale":
        manifest = json.loads((path / "manifest.json").read_text())
        manifest["key"]["metaworld"] = "0.0.1"
        (path / "manifest.json").write_text(json.dumps(manifest))
    else:
        (path / "action.memmap").unlink()
    with pytest.warns(UserWarning, match="corrupt or stale"):
        rebuilt = collect_demonstrations(task, **kw)
    assert (rebuilt == fresh).all()
    assert cache.load(tmp_path, cache.cache_key(task=task, n=2, max_steps=200, seed=0)) is not None
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name]  # temporary folders cleaned up


def test_default_cache_dir_follows_env_var(monkeypatch, tmp_path):
    monkeypatch.setenv("LONGHORIZON_CACHE", str(tmp_path))
    assert cache.default_cache_dir() == tmp_path / "demos"


# --- evaluation -------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def pool():
    with EvalPool(workers=2, envs_per_task=2) as p:
        yield p


def _zero(obs, task_ids):
    return torch.zeros(len(obs), 4)


def test_expert_succeeds_and_zero_policy_fails(pool):
    expert = ScriptedExpertPolicy(tasks=FAST)
    success = pool.evaluate(expert, tasks=FAST, task_ids=[0, 1], episodes=4, seed=0)
    assert success.shape == (2, 4) and success.mean() >= 0.75
    zero = pool.evaluate(_zero, tasks=FAST, task_ids=[0, 1], episodes=4, seed=0)
    assert zero.mean() <= 0.25


def test_evaluate_same_for_any_worker_count_and_shards_merge(pool):
    # Task ids are swapped on purpose: the policy must follow task_ids, not positions.
    expert = ScriptedExpertPolicy(tasks=FAST[::-1])
    kw = dict(tasks=FAST, task_ids=[1, 0], episodes=4, seed=3)
    two = pool.evaluate(expert, **kw)
    one = evaluate(expert, workers=1, **kw)
    np.testing.assert_array_equal(one, two)
    halves = [pool.evaluate(expert, shard=(r, 2), **kw) for r in range(2)]
    assert np.isnan(halves[0][:, 1::2]).all() and not np.isnan(halves[0][:, ::2]).any()
    np.testing.assert_array_equal(merge_shards(halves), two)


def test_pool_shuts_down_workers_on_error():
    def broken(obs, task_ids):
        raise KeyError("policy bug")

    p = EvalPool(workers=1)
    procs = list(p._processes)
    with pytest.raises(KeyError):
        p.evaluate(broken, tasks=FAST[:1], task_ids=[0], episodes=1, seed=0)
    assert p.closed and not any(proc.is_alive() for proc in procs)
    with pytest.raises(RuntimeError, match="closed"):
        p.evaluate(_zero, tasks=FAST[:1], task_ids=[0], episodes=1, seed=0)


def test_a_worker_whose_pool_is_gone_ends_quietly(capfd):
    """A worker replying to a pool killed mid-evaluation (its pipe closed) exits at once, without a traceback."""
    import multiprocessing as mp

    from envs.metaworld.workers import eval_worker

    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    worker = ctx.Process(target=eval_worker, args=(child,), daemon=True)
    worker.start()
    child.close()
    parent.send(("start", [(0, FAST[0], [(0, 0)])], 5))
    parent.close()  # gone before the worker builds its simulator and replies
    worker.join(timeout=120)
    assert worker.exitcode == 0
    assert "Traceback" not in capfd.readouterr().err


def test_dead_worker_is_reported():
    p = EvalPool(workers=1)
    p._processes[0].kill()
    p._processes[0].join()
    with pytest.raises(RuntimeError, match="died"):
        p.evaluate(_zero, tasks=FAST[:1], task_ids=[0], episodes=1, seed=0)
    assert p.closed
