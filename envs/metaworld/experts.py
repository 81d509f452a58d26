"""Meta-World's hand-designed experts (``metaworld.policies``) as plain and batched policies.

The batched form has the signature evaluation expects of a learner, so it serves as an upper bound in tests
and sanity checks of the evaluation path.

Examples:
    >>> policy = ScriptedExpertPolicy(tasks=["push-v3", "reach-v3"])  # doctest: +SKIP
    >>> evaluate(policy, tasks=["push-v3", "reach-v3"], task_ids=[0, 1], episodes=10, seed=0)  # doctest: +SKIP
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np
import torch

from envs.metaworld.benchmarks import canonical_task
from envs.metaworld.env import quiet_metaworld_warnings
from envs.metaworld.workers import scripted_policy


class ScriptedExpert:
    """The scripted expert of one task: ``expert(obs [39]) -> raw action [4]`` (float32, unclipped).

    Args:
        task: Meta-World v3 task name.
    """

    def __init__(self, task: str) -> None:
        self.task = canonical_task(task)
        self._policy = scripted_policy(self.task)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        with warnings.catch_warnings():
            quiet_metaworld_warnings()
            return np.asarray(self._policy.get_action(np.asarray(obs, dtype=np.float64)), dtype=np.float32)


class ScriptedExpertPolicy:
    """Scripted experts behind the batched policy interface ``policy(obs [B, 39], task_ids [B]) -> [B, 4]``.

    Args:
        tasks: task names; ``task_ids`` index into this list (e.g. ``Benchmark.tasks``).
    """

    def __init__(self, *, tasks: Sequence[str]) -> None:
        self.experts = [ScriptedExpert(t) for t in tasks]

    def __call__(self, obs: torch.Tensor, task_ids: torch.Tensor) -> torch.Tensor:
        obs_np = obs.detach().cpu().numpy()
        actions = [self.experts[int(i)](o) for o, i in zip(obs_np, task_ids.tolist())]
        return torch.from_numpy(np.stack(actions)) if actions else torch.zeros(0, 4)
