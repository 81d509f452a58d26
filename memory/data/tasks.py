"""The task registry: how to make demonstrations and environments of each memory task, by name.

LTMB (Hallway, Ordering, Counting) and Memory Gym (Mortar Mayhem, Mystery Path, Searing Spotlights) are registered
here; the producers and env builders are ``"module:function"`` references imported lazily, in the worker process.
A package adds tasks of its own under the entry-point group ``longhorizon.memory_tasks`` (:func:`load_plugins`).
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.metadata
import warnings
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
        config: the task's config layer, in place of ``configs/memory/tasks/<task>.yaml`` (a task of another
            package has no file there), e.g. ``{"data": {"n": 2000, "env_kwargs": {"length": 8}}}``.
    """

    producer: str
    make_env: str
    name: str
    embedder: str
    settings: str | None = None
    recall: str = "observations"
    config: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        if self.recall not in RECALL_MODES:
            raise ValueError(f"recall must be one of {', '.join(RECALL_MODES)}, got {self.recall!r}")
        if self.embedder not in EMBEDDERS:
            raise ValueError(f"embedder must be one of {', '.join(EMBEDDERS)}, got {self.embedder!r}")
        if self.config is not None and not isinstance(self.config, Mapping):
            raise ValueError(f"config must be a mapping of config keys, got {self.config!r}")


# The observation embedders of memory.model.build_model: Minigrid's 7x7x3 view, or RGB frames (the Nature CNN).
EMBEDDERS = ("minigrid", "nature")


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


BUILTIN_TASKS = frozenset(TASKS)
ENTRY_POINT_GROUP = "longhorizon.memory_tasks"
# Tasks a package declared that cannot be used, with why (``--task`` names it in its refusal).
PLUGIN_PROBLEMS: dict[str, str] = {}


def load_plugins() -> None:
    """Register the tasks installed packages declare under ``longhorizon.memory_tasks``: ``name = "module:SPEC"``,
    a :class:`TaskSpec` (or a function of no arguments returning one). Run on import, so that spawned generation and
    rollout workers know them too. A name taken by a built-in task is left out with a warning; a declaration that
    cannot be loaded is kept in :data:`PLUGIN_PROBLEMS`."""
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        if ep.name in BUILTIN_TASKS:
            warnings.warn(f"memory task {ep.name!r} of entry point {ep.value!r} left out: a built-in task has the "
                          "name", stacklevel=2)
            continue
        try:
            spec = ep.load()
            if callable(spec) and not isinstance(spec, TaskSpec):
                spec = spec()
            if not isinstance(spec, TaskSpec):
                raise TypeError(f"it is a {type(spec).__name__}, not a memory.data.tasks.TaskSpec")
            register_task(ep.name, spec)
            PLUGIN_PROBLEMS.pop(ep.name, None)
        except Exception as err:  # noqa: BLE001 - any failure of another package's code is reported, not raised here
            PLUGIN_PROBLEMS[ep.name] = f"entry point {ep.value!r} cannot be used: {err}"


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


load_plugins()
