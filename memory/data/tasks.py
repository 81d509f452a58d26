"""The task registry: how to make demonstrations and environments of each memory task, by name.

LTMB (Hallway, Ordering, Counting) and Memory Gym (Mortar Mayhem, Mystery Path, Searing Spotlights) are registered
here; the producers and env builders are ``"module:function"`` references imported lazily, in the worker process.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable, Mapping
from typing import Any

from memory.tokens import RECALL_MODES


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """How to make demonstrations and environments of one task, by name (imported lazily, in the worker process).

    Attributes:
        producer: ``"module:function"`` called as ``fn(name, seed=..., env_kwargs=...)``, returning an object with
            ``observations [T, *obs]``, ``actions [T]``, ``pairs [K, 2]`` and ``success`` (``envs.ltmb.Episode``).
        make_env: ``"module:function"`` called as ``fn(name, **env_kwargs)``, a gymnasium env whose observation is
            the stored frame and whose last ``info`` says ``success``.
        name: the task name those functions take.
        embedder: the observation embedder of the model (``memory.model.build_model`` kind).
        settings: optional ``"module:function"`` called as ``fn(name, env_kwargs)``, returning the settings the env
            actually runs with (defaults filled in, no-op values dropped). The dataset cache key hashes those, so
            settings given in different but equivalent ways share one cached dataset.
        recall: how the task's annotator means its pairs, ``"observations"`` (``o_p`` is recalled) or ``"tokens"``
            (``o_p`` and ``a_p``: every previous token, as the thesis' Searing Spotlights annotator); see
            :mod:`memory.tokens`. It maps stored pairs onto tokens, so changing it needs no new dataset.
    """

    producer: str
    make_env: str
    name: str
    embedder: str
    settings: str | None = None
    recall: str = "observations"

    def __post_init__(self) -> None:
        if self.recall not in RECALL_MODES:
            raise ValueError(f"recall must be one of {', '.join(RECALL_MODES)}, got {self.recall!r}")


# The tasks ``memory.fit --task`` accepts. Memory Gym adds its own with :func:`register_task`.
TASKS: dict[str, TaskSpec] = {
    task: TaskSpec("envs.ltmb:expert_episode", "envs.ltmb:make_env", task, "minigrid")
    for task in ("hallway", "ordering", "counting")
}

# The thesis' dataset sizes (appendix, "Environment Settings").
THESIS_SIZES = {
    "hallway": 5000,
    "ordering": 5000,
    "counting": 10000,
    "mortar-mayhem": 4000,
    "mystery-path": 4000,
    "searing-spotlights": 40000,
}


def register_task(task: str, spec: TaskSpec) -> None:
    """Register (or replace) a task: its expert producer, env builder and embedder."""
    refs = [spec.producer, spec.make_env] + ([spec.settings] if spec.settings is not None else [])
    for ref in refs:
        if ":" not in ref:
            raise ValueError(f"{ref!r} must look like 'module:function'")
    TASKS[task] = spec


# Memory Gym: 84x84 RGB frames through the Nature CNN. Registered here, beside LTMB, so that spawned
# generation and rollout workers know the tasks too; envs.memorygym is only imported when a task is used.
for _task in ("mortar-mayhem", "mystery-path", "searing-spotlights"):
    register_task(_task, TaskSpec("envs.memorygym:expert_episode", "envs.memorygym:make_env", _task, "nature",
                                  settings="envs.memorygym:resolve_settings",
                                  recall="tokens" if _task == "searing-spotlights" else "observations"))


def resolve_ref(producer: str) -> Callable[..., Any]:
    module, _, name = producer.partition(":")
    return getattr(importlib.import_module(module), name)


def make_task_env(task: str, **env_kwargs: Any):
    """Build the environment of a registered task (``TASKS[task].make_env``)."""
    spec = TASKS[task]
    return resolve_ref(spec.make_env)(spec.name, **env_kwargs)


def num_actions_of(task: str, env_kwargs: Mapping[str, Any]) -> int:
    env = make_task_env(task, **env_kwargs)
    try:
        return int(env.action_space.n)
    finally:
        env.close()
