"""Chance level of a memory task: the success rate of a uniformly random policy at a preset's environment settings.

Each episode is one of the evaluation seeds a run of seed ``--seed`` rolls out (``memory.rollout.eval_seeds``), in
the environment its preset builds (``data.env_kwargs``); actions are drawn uniformly from the action space until the
episode ends. Reports the successes, the trials and the rate, the number a task's results are read against.

Usage::

    python benchmarks/random_policy.py searing-spotlights            # small preset, 500 episodes
    python benchmarks/random_policy.py mystery-path --trials 1000 --preset paper
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np


def chance(task: str, *, preset: str, trials: int, seed: int, action_seed: int) -> dict:
    from memory.config import build_config
    from memory.data.tasks import make_task_env
    from memory.rollout import eval_seeds

    cfg = build_config(task=task, method="vanilla", preset=preset)
    env = make_task_env(task, **cfg.data.env_kwargs)
    rng = np.random.default_rng(action_seed)
    successes = 0
    try:
        for episode_seed in eval_seeds(seed, trials):
            env.reset(seed=int(episode_seed))
            info: dict = {}
            done = False
            while not done:
                _, _, terminated, truncated, info = env.step(int(rng.integers(env.action_space.n)))
                done = terminated or truncated
            successes += bool(info.get("success", False))
    finally:
        env.close()
    return {"task": task, "preset": preset, "env_kwargs": cfg.data.env_kwargs, "trials": trials,
            "successes": successes, "success_rate": successes / trials}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("task", help="a memory task")
    p.add_argument("--preset", default="small")
    p.add_argument("--trials", type=int, default=500)
    p.add_argument("--seed", type=int, default=1, help="the run seed whose evaluation episodes are used")
    p.add_argument("--action-seed", type=int, default=0, help="seed of the random actions")
    p.add_argument("--json", default=None, help="also write the result here")
    args = p.parse_args(argv)
    result = chance(args.task, preset=args.preset, trials=args.trials, seed=args.seed, action_seed=args.action_seed)
    print(f"{args.task} ({args.preset}): a random policy succeeds in {result['successes']} of {args.trials} "
          f"episodes ({100 * result['success_rate']:.1f}%)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)
            f.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
