"""Meta-World side of the lifelong package: benchmarks as data, envs, scripted experts, evaluation rollouts.

Names load lazily (PEP 562) so that worker processes, which import only :mod:`envs.metaworld.workers`, do not
pay for torch and tensordict.

Examples:
    >>> from envs.metaworld import get_benchmark, collect_demonstrations, EvalPool  # doctest: +SKIP
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "BENCHMARK_NAMES": "benchmarks",
    "TASK_NAMES": "benchmarks",
    "Benchmark": "benchmarks",
    "Bucket": "benchmarks",
    "BucketPart": "benchmarks",
    "UnknownNameError": "benchmarks",
    "bucket_indices": "benchmarks",
    "canonical_task": "benchmarks",
    "get_benchmark": "benchmarks",
    "max_lengths": "benchmarks",
    "MAX_EPISODE_STEPS": "env",
    "MetaWorldEnv": "env",
    "episode_seed": "env",
    "make_env": "env",
    "DEMO_KEYS": "demos",
    "collect_demonstrations": "demos",
    "demo_stats": "demos",
    "ScriptedExpert": "experts",
    "ScriptedExpertPolicy": "experts",
    "EvalPool": "rollout",
    "evaluate": "rollout",
    "shard_episodes": "rollout",
    "merge_shards": "rollout",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
