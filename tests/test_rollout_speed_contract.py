"""What keeps rollouts cheap gives the same results: Meta-World resets that settle the hand once, one-thread
evaluation workers, Memory Gym envs stepped side by side and kept across evaluations, a preallocated KV cache,
and the Nature CNN's memory layouts."""

from __future__ import annotations

import os
import sys
import time
import warnings

import numpy as np
import pytest
import torch

from envs.metaworld import EvalPool, get_benchmark
from envs.metaworld import env as metaworld_env
from memory.embedders import NatureCNN
from memory.model import build_model

# CW10, and the tasks whose reset_model needs the simulator's frames (lever-pull) or override the hand reset.
RESET_TASKS = (*get_benchmark("cw10").tasks, "lever-pull-v3", "faucet-open-v3", "window-open-v3")


def _episode(env, policy, seed: int, steps: int = 30) -> list[np.ndarray]:
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for _ in range(steps):
        obs, reward, _, _, info = env.step(np.asarray(policy.get_action(obs), np.float32))
        out += [obs, np.array([reward, info["success"]])]
    return out


def test_a_reset_that_settles_the_hand_once_gives_meta_worlds_episodes(monkeypatch):
    from metaworld.policies import ENV_POLICY_MAP

    warnings.filterwarnings("ignore")
    for task in RESET_TASKS:
        ours, theirs = metaworld_env.MetaWorldEnv(task=task), metaworld_env.MetaWorldEnv(task=task)
        policy = ENV_POLICY_MAP[task]()
        for seed in (0, 3):
            a = _episode(ours, policy, seed)
            with monkeypatch.context() as m:
                m.setattr(metaworld_env, "_reset_settling_once", lambda env: env.reset())
                b = _episode(theirs, policy, seed)
            assert all(np.array_equal(x, y) for x, y in zip(a, b)), (task, seed)
        ours.close()
        theirs.close()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_evaluation_workers_start_with_one_thread_pools():
    before = os.environ.get("OMP_NUM_THREADS")
    with EvalPool(workers=1) as pool:
        deadline = time.time() + 30
        while True:  # a worker still being spawned shows an empty environ for a moment (seen on a loaded machine)
            environ = open(f"/proc/{pool._processes[0].pid}/environ", "rb").read().split(b"\0")
            if any(environ) or time.time() > deadline:
                break
            time.sleep(0.05)
    assert b"OMP_NUM_THREADS=1" in environ and b"OPENBLAS_NUM_THREADS=1" in environ
    assert os.environ.get("OMP_NUM_THREADS") == before  # the parent's own setting is left as it was


@pytest.mark.parametrize("kind", ["minigrid", "nature"])
def test_a_preallocated_cache_gives_the_same_logits(kind):
    torch.manual_seed(0)
    model = build_model(kind, num_actions=4, d_model=32, n_layers=2, n_heads=2, d_ff=64, max_steps=40).eval()
    B, T = 3, 12
    obs = (torch.randint(0, 3, (B, T, 7, 7, 3)) if kind == "minigrid"
           else torch.randint(0, 255, (B, T, 84, 84, 3), dtype=torch.uint8))
    actions = torch.randint(0, 4, (B, T))
    with torch.inference_mode():
        out = []
        for cache in (model.init_cache(B), model.init_cache(B, max_steps=T)):
            logits = [model.step(obs[:, 0], cache)]
            logits += [model.step(obs[:, t], cache, prev_action=actions[:, t - 1]) for t in range(1, T)]
            out.append(torch.stack(logits))
        assert model.init_cache(B, max_steps=T).layers[0].capacity == 2 * T
    torch.testing.assert_close(out[0], out[1], rtol=0, atol=1e-6)


@pytest.mark.parametrize("memory_format", ["contiguous", "channels_last"])
def test_the_nature_cnns_layouts_give_the_same_features(memory_format):
    torch.manual_seed(0)
    ref = NatureCNN(16, frame_size=84, memory_format="input")
    other = NatureCNN(16, frame_size=84, memory_format=memory_format)
    other.load_state_dict(ref.state_dict())
    frames = torch.randint(0, 255, (4, 84, 84, 3), dtype=torch.uint8)
    torch.testing.assert_close(other(frames), ref(frames), rtol=1e-5, atol=1e-5)


def test_the_nature_cnns_default_layout_is_the_measured_fastest_for_its_frame_size():
    assert NatureCNN(16, frame_size=84).memory_format == "contiguous"
    assert NatureCNN(16, frame_size=42).memory_format == "input"
    with pytest.raises(ValueError, match="memory_format must be .*got 'nhwc'"):
        NatureCNN(16, memory_format="nhwc")


class _OneByOne:
    """Hides an env's split calls, so that a wave steps it the plain way."""

    def __init__(self, env) -> None:
        self.env = env

    def reset(self, **kw):
        return self.env.reset(**kw)

    def step(self, action):
        return self.env.step(action)


def test_memory_gym_envs_stepped_side_by_side_and_kept_give_the_same_results():
    pytest.importorskip("memory_gym")
    from memory.module import build_policy
    from memory.rollout import close_envs, eval_seeds, evaluate, run_wave

    settings = {"command_count": [2], "command_show_duration": [1], "command_show_delay": [0],
                "explosion_delay": [3], "explosion_duration": [1], "frame_size": 42}
    spec = {"kind": "nature", "num_actions": 4, "d_model": 16, "n_layers": 1, "n_heads": 1, "d_ff": 16,
            "dropout": 0.0, "max_steps": 64, "obs_shape": (42, 42, 3)}
    torch.manual_seed(0)
    model = build_policy(spec).eval()
    seeds = eval_seeds(1, 6)
    kept: list = []
    try:
        first = evaluate(spec, model.state_dict(), task="mortar-mayhem", env_kwargs=settings, seeds=seeds,
                         workers=0, wave=3, model=model, envs=kept)
        assert len(kept) == 3
        pids = [env.pid for env in kept]
        again = evaluate(spec, model.state_dict(), task="mortar-mayhem", env_kwargs=settings, seeds=seeds,
                         workers=0, wave=3, model=model, envs=kept)
        assert [env.pid for env in kept] == pids  # the same env processes, not new ones
        fresh = evaluate(spec, model.state_dict(), task="mortar-mayhem", env_kwargs=settings, seeds=seeds,
                         workers=0, wave=3, model=model)
        assert first == again == fresh
        side_by_side = run_wave(model, kept, seeds[:3])
        one_by_one = run_wave(model, [_OneByOne(env) for env in kept], seeds[:3])
        assert side_by_side == one_by_one
    finally:
        close_envs(kept)
    assert not kept
