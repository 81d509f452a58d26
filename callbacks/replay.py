"""Generative replay on bucket events: t-DGR (thesis chapter 2, Algorithm 1), DGR and CRIL.

All three follow the same loop, keyed on bucket events only (no task boundary is needed, so BB10 works as is):

* **bucket start** ``k > 0``: with replay ratio ``r``, replay ``n = r |D| / (1 - r)`` trajectories, where ``|D|`` is
  the number of trajectories in the current bucket, spread evenly over the tasks the generator has seen (their true
  task ids); label every replayed state with the *previous* learner's action (the learner as it stands at the bucket
  start, before any training on the new bucket) and expose the replay as a batch source of weight ``r``, so a
  fraction ``r`` of every batch is replay;
* **bucket end**: train the generator on the bucket's real data plus its own replay (Algorithm 1's augmented
  dataset ``D``), ``steps_per_task`` steps (plus ``warmup_steps`` the first time), and measure its replay quality
  on held-out real demonstrations of every task seen so far.

How each method makes a replayed trajectory of length ``L`` (``L``: the longest trajectory seen so far, the thesis'
choice, or each task's own longest length, ``replay_length: per_task``, what the reference code did):

* ``tdgr`` (:class:`TDGRStrategy`): the generator is conditioned on the trajectory timestep and samples state
  ``s_j`` for every ``j = 0 .. L-1`` (window 1, the thesis), or windows of ``W`` frames starting at ``0, W, 2W, ..``
  concatenated (the reference code's window 16);
* ``dgr`` (:class:`DGRStrategy`): the same budget of ``n L`` states, sampled i.i.d. (no timestep conditioning);
* ``cril`` (:class:`CRILStrategy`): a start-state generator (conditioned on the task only, trained on first
  states) plus a dynamics model ``(s, a) -> s'`` trained on real and replayed transitions; a trajectory is rolled
  out autoregressively from a generated start state with the previous learner for ``L`` steps.

Every generator is a :class:`lifelong.generative.Generator` (``generator: diffusion | gan``). All random work at a
bucket event is seeded from ``(run seed, bucket)`` and depends only on checkpointed state (the learner, this
strategy's state dict, and files in its artifact folder), so a run killed anywhere ends with the same results:
generation is written in chunks that a resumed run reuses, and generator training resumes from its own
``last.ckpt`` (``lifelong.generative.train_generator``). The state dict holds only counters and paths (relative to
the artifact folder); buffers and generator checkpoints live beside the run's checkpoints.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import re
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import fields
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Literal

import lightning.pytorch as pl
import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from configs import ConfigError, UsageError, check_choice
from configs.integrity import checked, read_torch
from lifelong.data import (
    ACTION,
    LENGTH,
    OBS,
    TASK,
    TIMESTEP,
    TRAJECTORY,
    BatchSource,
    derive_seed,
    load_tensordict,
    save_tensordict,
)
from lifelong.strategy import Strategy, StreamDispatcher
from lifelong.stream import Stream, StreamBucket

if TYPE_CHECKING:
    from lifelong.generative import Generator
    from lifelong.learner import Learner

REPLAY_LENGTHS: tuple[str, ...] = ("global", "per_task")
BACKBONES: tuple[str, ...] = ("diffusion", "gan")
GEN_TASK = "task"  # the generator library's name for the task condition
NEXT_OBS = "next_observation"
QUALITY_FILE = "replay_quality.json"
QUALITY_PLOT = "replay_quality.png"


# -- the replay budget (Algorithm 1, lines 4-6) ---------------------------------------------------------------------
def replay_count(num_trajectories: int, ratio: float) -> int:
    """Trajectories to replay so that they make a fraction ``ratio`` of the augmented dataset: ``r |D| / (1 - r)``.

    Examples:
        >>> replay_count(100, 0.9), replay_count(3, 0.5), replay_count(10, 0.0)
        (900, 3, 0)
    """
    check_ratio(ratio)
    return round(ratio * num_trajectories / (1.0 - ratio))


def check_ratio(ratio: float) -> float:
    """The replay ratio, validated (``0 <= r < 1``, thesis section 2.4).

    Raises:
        ConfigError: naming the bad value and the accepted range.
    """
    try:
        r = float(ratio)
    except (TypeError, ValueError):
        raise ConfigError(f"replay ratio must be a number in [0, 1), got {ratio!r}") from None
    if not 0.0 <= r < 1.0 or math.isnan(r):
        raise ConfigError(f"replay ratio must be in [0, 1) (0 <= r < 1; the thesis uses 0.9, its ablation "
                          f"0.5..0.9), got {ratio!r}")
    return r


def spread_evenly(n: int, k: int) -> list[int]:
    """``n`` items over ``k`` bins, as evenly as integers allow (the first ``n % k`` bins get one more).

    Examples:
        >>> spread_evenly(10, 3)
        [4, 3, 3]
    """
    if k <= 0:
        return []
    return [n // k + (1 if i < n % k else 0) for i in range(k)]


def trajectory_keys(td: TensorDict) -> torch.Tensor:
    """One integer per step identifying its trajectory across tasks (``task_id``, ``trajectory`` pairs)."""
    return td[TASK].long() * 1_000_000 + td[TRAJECTORY].long()


def trajectory_lengths(td: TensorDict) -> dict[int, int]:
    """The longest trajectory of every task in a flat step TensorDict (``length`` if present, else counted)."""
    out: dict[int, int] = {}
    keys = trajectory_keys(td)
    uniq, counts = torch.unique(keys, return_counts=True)
    for key, count in zip(uniq.tolist(), counts.tolist()):
        t = key // 1_000_000
        out[t] = max(out.get(t, 0), int(count))
    if LENGTH in td:
        for t in list(out):
            out[t] = max(out[t], int(td[LENGTH][td[TASK] == t].max()))
    return out


def num_trajectories(td: TensorDict) -> int:
    """Distinct trajectories in a flat step TensorDict (``|D|`` of Algorithm 1)."""
    return int(torch.unique(trajectory_keys(td)).numel()) if td.shape[0] else 0


def clipped_transitions(td: TensorDict) -> TensorDict:
    """``(observation, action, next_observation, task)`` of consecutive steps, actions clipped to [-1, 1].

    The environment clips every action it executes, and the learner labels replay with clipped actions, so the
    dynamics model learns the effect of the actions it will be rolled out with.
    """
    from lifelong.generative.dynamics import transitions

    out = transitions(td)
    out.set(ACTION, out[ACTION].clamp(-1.0, 1.0))
    return out


def _rank_zero_work(trainer: pl.Trainer) -> bool:
    return trainer.is_global_zero


class _RunLoggers:
    """The run's Lightning loggers as the one logger ``train_generator`` takes: generator and critic losses go to
    ``metrics.csv`` and TensorBoard as ``<strategy>/<model>/<loss>``, at the generator's own step count."""

    def __init__(self, loggers: Sequence[Any]) -> None:
        self.loggers = list(loggers)

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        for logger in self.loggers:
            logger.log_metrics(dict(metrics), step=step)

    @classmethod
    def of(cls, trainer: pl.Trainer) -> "_RunLoggers | None":
        """The trainer's loggers, or None when it has none (the training loops then log nothing)."""
        return cls(trainer.loggers) if trainer.loggers else None


def _barrier(trainer: pl.Trainer) -> None:
    if trainer.world_size > 1:
        trainer.strategy.barrier()


def _accelerator(learner: Learner) -> str:
    return "gpu" if learner.device.type == "cuda" else "cpu"


@contextlib.contextmanager
def _quiet_lightning():
    """Silence the nested generator Trainer's start-up notices (GPU/TPU available, tips) in the run's output."""
    loggers = [logging.getLogger(n) for n in ("lightning.pytorch", "lightning.fabric", "lightning")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.WARNING)
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


def _progress(trainer: pl.Trainer) -> bool:
    """Show progress bars for the strategy's own long work (generator training) when the run shows its own."""
    return trainer.is_global_zero and trainer.progress_bar_callback is not None


def _write_json(path: Path, data: Any) -> None:
    from configs import write_json_atomic

    write_json_atomic(path, data)


def _read_json(path: Path) -> Any:
    return json.loads(checked(path).read_text())


# -- the strategies ---------------------------------------------------------------------------------------------
class ReplayStrategy(Strategy):
    """The shared loop of the generative-replay strategies (see the module docstring).

    Subclasses say how a generator is configured (``timestep_conditioned``), what it is trained on
    (:meth:`generator_data`), and how replayed states are made (:meth:`generate_chunk`).

    Args:
        replay_ratio: ``r`` in [0, 1): the fraction of every batch that is replay (thesis 0.9).
        generator: the backbone, ``"diffusion"`` or ``"gan"``.
        generator_config: keyword arguments of :class:`lifelong.generative.GeneratorConfig` (sizes, steps,
            sampler); ``backbone`` and ``timestep_conditioned`` are set by the method.
        replay_length: ``"global"`` (``L`` = the longest trajectory seen so far, the thesis) or ``"per_task"``
            (each task's own longest trajectory, the reference code).
        max_timestep: the longest trajectory the generator is built for (the demonstrations' step limit).
        quality_demos: held-out expert demonstrations per task for the replay-quality curve (0: no curve).
        quality_seed: base seed of those demonstrations (distinct from the training demonstrations' seed 0).
        generation_chunk: generator units (states, windows or rollouts) per generation chunk; each chunk is
            written to disk, so a run killed mid-generation resumes from the chunks it finished.
        generator_checkpoint: start from this generator checkpoint instead of a fresh one (refused when it was
            trained on another benchmark or observation size).
        generator_ckpt_every: generator (and dynamics) training steps between resumable checkpoints.
    """

    name: ClassVar[str] = "replay"
    conflicts_with: ClassVar[frozenset[str]] = frozenset({"multitask", "tdgr", "dgr", "cril"})
    timestep_conditioned: ClassVar[bool] = True

    def __init__(
        self,
        *,
        replay_ratio: float = 0.9,
        generator: Literal["diffusion", "gan"] = "diffusion",
        generator_config: Mapping[str, Any] | None = None,
        replay_length: Literal["global", "per_task"] = "global",
        max_timestep: int = 200,
        quality_demos: int = 10,
        quality_seed: int = 1000,
        generation_chunk: int = 8192,
        generator_checkpoint: str | None = None,
        generator_ckpt_every: int = 1000,
    ) -> None:
        from lifelong.generative import GeneratorConfig

        self.replay_ratio = check_ratio(replay_ratio)
        self.backbone = check_choice(str(generator), BACKBONES, what="generator")
        self.replay_length = check_choice(str(replay_length), REPLAY_LENGTHS, what="replay_length")
        if int(max_timestep) < 1:
            raise ConfigError(f"max_timestep must be a positive number of steps, got {max_timestep!r}")
        self.max_timestep = int(max_timestep)
        self.quality_demos = int(quality_demos)
        self.quality_seed = int(quality_seed)
        if int(generation_chunk) < 1:
            raise ConfigError(f"generation_chunk must be positive, got {generation_chunk!r}")
        self.generation_chunk = int(generation_chunk)
        self.generator_checkpoint = generator_checkpoint
        if int(generator_ckpt_every) < 1:
            raise ConfigError(f"generator_ckpt_every must be positive, got {generator_ckpt_every!r}")
        self.ckpt_every = int(generator_ckpt_every)
        self.generator_cfg = self._make_config(GeneratorConfig, generator_config, "generator_config")
        # -- checkpointed state (small): what the generator has seen, where its files are ------------------------
        self.seen_tasks: list[int] = []
        self.task_lengths: dict[int, int] = {}
        self.generator_file: str | None = None  # relative to the artifact folder
        self.generator_bucket = -1  # last bucket whose generator training finished
        self.replay_file: str | None = None
        self.replay_bucket = -1
        self.quality: list[dict[str, Any]] = []
        # -- in memory only ------------------------------------------------------------------------------------
        self._source: BatchSource | None = None
        self._source_file: str | None = None
        self._heldout: dict[int, TensorDict] = {}

    # -- configuration ------------------------------------------------------------------------------------------
    def _make_config(self, cls: type, options: Mapping[str, Any] | None, key: str, **forced: Any):
        options = dict(options or {})
        accepted = [f.name for f in fields(cls)]
        unknown = sorted(set(options) - set(accepted))
        if unknown:
            raise ConfigError(f"config key 'strategy_options.{self.name}.{key}.{unknown[0]}' is unknown "
                              f"(accepted: {', '.join(accepted)})")
        forced = {"backbone": self.backbone, "timestep_conditioned": self.timestep_conditioned, **forced}
        for k, v in forced.items():
            if k in options and options[k] != v and k != "backbone":
                raise ConfigError(f"strategy_options.{self.name}.{key}.{k} = {options[k]!r} contradicts the "
                                  f"{self.name} method ({k} = {v!r})")
            options[k] = v
        try:
            return cls(**options)
        except (TypeError, ValueError) as err:
            raise ConfigError(f"strategy_options.{self.name}.{key}: {err}") from None

    @property
    def window(self) -> int:
        return int(getattr(self.generator_cfg, "window", 1))

    # -- paths ------------------------------------------------------------------------------------------------
    def _dir(self, trainer: pl.Trainer) -> Path:
        return self.artifact_dir(trainer)

    def _bucket_dir(self, trainer: pl.Trainer, k: int) -> Path:
        path = self._dir(trainer) / f"bucket-{k + 1:02d}"
        path.mkdir(parents=True, exist_ok=True)
        return path

    def _run_dir(self, trainer: pl.Trainer) -> Path | None:
        root = StreamDispatcher.find(trainer).artifact_root
        return Path(root).parent if root is not None else None

    def _seed(self, trainer: pl.Trainer, *parts: Any) -> int:
        return derive_seed(StreamDispatcher.find(trainer).seed, self.name, *parts)

    def meta(self, trainer: pl.Trainer, obs_dim: int) -> dict[str, Any]:
        """What a generator checkpoint must match to be reused: benchmark, tasks and observation size."""
        return self.stream_meta(StreamDispatcher.find(trainer).stream, obs_dim)

    def stream_meta(self, stream: Stream, obs_dim: int | None = None) -> dict[str, Any]:
        """:meth:`meta` from a stream alone (``obs_dim`` left out when None: before the data loads)."""
        out = {"benchmark": stream.name, "tasks": list(stream.task_names)}
        if obs_dim is not None:
            out["obs_dim"] = int(obs_dim)
        return {**out, "strategy": self.name}

    def expected_identity(self, trainer: pl.Trainer, obs_dim: int) -> dict[str, Any]:
        """:meth:`meta` plus the generator's shape: a checkpoint of another backbone, window or step limit is
        refused too (it would load, then fail or silently replace this run's generator config)."""
        return self.identity_for(StreamDispatcher.find(trainer).stream, obs_dim)

    def identity_for(self, stream: Stream, obs_dim: int | None = None) -> dict[str, Any]:
        """:meth:`expected_identity` from a stream alone (``obs_dim`` left out when None: before the data loads)."""
        return {**self.stream_meta(stream, obs_dim), "backbone": self.backbone, "window": self.window,
                "max_timestep": self.max_timestep}

    # -- set-up: refuse an incompatible starting generator before any training --------------------------------
    def check_generator_checkpoint(self, expected: Mapping[str, Any]) -> None:
        """Refuse a ``generator_checkpoint`` that is missing, is not a generator checkpoint, or whose identity
        differs from ``expected`` (:meth:`expected_identity`, or the part of it known before the data is loaded).

        Raises:
            UsageError: naming the option, the file and what is wrong.
        """
        if not self.generator_checkpoint:
            return
        from lifelong.generative import Generator

        path = Path(self.generator_checkpoint)
        if not path.is_file():
            raise UsageError(f"strategy_options.{self.name}.generator_checkpoint: no file at {str(path)!r}")
        try:
            Generator.load(path, expected_meta=expected)
        except (ValueError, RuntimeError, KeyError) as err:
            raise UsageError(f"strategy_options.{self.name}.generator_checkpoint {str(path)!r} cannot be used in "
                             f"this run: {err}") from None
        except Exception as err:  # not a torch checkpoint at all (a text file, a truncated download)
            raise UsageError(f"strategy_options.{self.name}.generator_checkpoint {str(path)!r} is not a generator "
                             f"checkpoint (torch.load failed: {type(err).__name__}: {err})") from None

    def setup(self, trainer: pl.Trainer, pl_module: pl.LightningModule, stage: str) -> None:
        if self.generator_checkpoint:
            self.check_generator_checkpoint(self.expected_identity(trainer, self.obs_dim(trainer, 0)))

    # -- generators -------------------------------------------------------------------------------------------
    def new_generator(self, trainer: pl.Trainer, learner: Learner, obs_dim: int) -> Generator:
        """A fresh generator (seeded from the run seed) or the configured ``generator_checkpoint``."""
        from lifelong.generative import Generator

        meta = self.meta(trainer, obs_dim)
        if self.generator_checkpoint:
            return Generator.load(self.generator_checkpoint, expected_meta=self.expected_identity(trainer, obs_dim))
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self._seed(trainer, "init"))
            # train_generator fits the normaliser on the data of every bucket it trains on
            return Generator(self.generator_cfg, obs_dim=obs_dim, num_tasks=learner.num_tasks,
                             max_timestep=self.max_timestep, meta=meta)

    def load_generator(self, trainer: pl.Trainer, obs_dim: int) -> Generator:
        """The generator of the last finished bucket, from its checkpoint in the artifact folder."""
        from lifelong.generative import Generator

        if self.generator_file is None:
            raise RuntimeError(f"{self.name}: no generator has been trained yet")
        return Generator.load(checked(self._dir(trainer) / self.generator_file),
                              expected_meta=self.expected_identity(trainer, obs_dim))

    def generator_data(self, real: TensorDict, replay: TensorDict | None) -> TensorDict:
        """What the generator trains on: the bucket's real states plus the replayed ones (Algorithm 1's ``D``)."""
        parts = [self.to_generator_format(real)]
        if replay is not None and replay.shape[0]:
            parts.append(self.to_generator_format(replay))
        return torch.cat(parts, 0) if len(parts) > 1 else parts[0]

    def to_generator_format(self, td: TensorDict) -> TensorDict:
        """Flat steps (observation, timestep, task_id, trajectory) -> the generator's batch keys (windows if W > 1)."""
        from lifelong.generative import make_windows

        steps = TensorDict({OBS: td[OBS].float(), TIMESTEP: td[TIMESTEP].long(), GEN_TASK: td[TASK].long(),
                            TRAJECTORY: td[TRAJECTORY].long()}, batch_size=td.shape)
        return make_windows(steps, self.window)

    def train_steps(self) -> int:
        """Generator steps for this bucket (the warm-up is added on the first bucket of a fresh generator, not to a
        ``generator_checkpoint``)."""
        cfg = self.generator_cfg
        fresh = self.generator_file is None and not self.generator_checkpoint
        return int(cfg.steps_per_task) + (int(cfg.warmup_steps) if fresh else 0)

    def _train_generator(self, trainer, learner, k, gen, data, *, tag: str, steps: int) -> Path:
        """Train ``gen`` (resumable) and keep its final checkpoint as ``<tag>-bucket-XX.ckpt``; returns the path."""
        from lifelong.generative import train_generator

        work = self._bucket_dir(trainer, k) / f"{tag}-train"
        if (work / "last.ckpt").exists():
            checked(work / "last.ckpt")  # a damaged one is named here, not in the zip reader
        if trainer.is_global_zero:
            print(f"[{self.name}] bucket {k + 1}: training the {tag} for {steps} steps on {data.shape[0]} samples",
                  flush=True)
        with _quiet_lightning():
            gen = train_generator(gen, data, steps=steps, ckpt_dir=work, seed=self._seed(trainer, tag, "train", k),
                                  accelerator=_accelerator(learner), progress=_progress(trainer),
                                  ckpt_every=self.ckpt_every, log_prefix=f"{self.name}/{tag}",
                                  logger=_RunLoggers.of(trainer))
        return gen.save(self._dir(trainer) / f"{tag}-bucket-{k + 1:02d}.ckpt")  # weights and identity, atomically

    # -- bucket events ------------------------------------------------------------------------------------------
    def on_bucket_start(self, trainer: pl.Trainer, learner: Learner, bucket_index: int, bucket: StreamBucket) -> None:
        self._source, self._source_file = None, None
        self._prune(trainer)
        if self.generator_file is None or self.replay_ratio == 0.0:
            self.replay_file, self.replay_bucket = None, -1
            return
        real = trainer.datamodule.bucket_data(bucket_index)
        plan = self.plan(real)
        if sum(c for _, c, _ in plan) == 0:
            self.replay_file, self.replay_bucket = None, -1
            return
        rel = f"bucket-{bucket_index + 1:02d}/replay"
        if _rank_zero_work(trainer):
            replay = self.generate(trainer, learner, bucket_index, plan)
            if trainer.is_global_zero:
                print(f"[{self.name}] bucket {bucket_index + 1}: replayed {replay.shape[0]} states "
                      f"({sum(c for _, c, _ in plan)} trajectories of tasks {[t for t, _, _ in plan]}, "
                      f"lengths {sorted({n for _, _, n in plan})})", flush=True)
        _barrier(trainer)
        self.replay_file, self.replay_bucket = rel, bucket_index

    def on_bucket_end(self, trainer: pl.Trainer, learner: Learner, bucket_index: int, bucket: StreamBucket) -> None:
        real = trainer.datamodule.bucket_data(bucket_index)
        replay = self.replay(trainer) if self.replay_bucket == bucket_index else None
        if _rank_zero_work(trainer):
            self.train_models(trainer, learner, bucket_index, real, replay)
        _barrier(trainer)
        self.generator_file = f"generator-bucket-{bucket_index + 1:02d}.ckpt"
        self.generator_bucket = bucket_index
        for t, n in trajectory_lengths(real).items():
            self.task_lengths[t] = max(self.task_lengths.get(t, 0), n)
        self.seen_tasks = sorted(set(self.seen_tasks) | set(self.task_lengths))
        self.measure_quality(trainer, bucket_index, real[OBS].shape[-1])

    def train_models(self, trainer, learner, k: int, real: TensorDict, replay: TensorDict | None) -> None:
        """Bucket end: train the generator on real plus replay (subclasses add their own models)."""
        obs_dim = real[OBS].shape[-1]
        gen = self.load_generator(trainer, obs_dim) if self.generator_file else \
            self.new_generator(trainer, learner, obs_dim)
        self._train_generator(trainer, learner, k, gen, self.generator_data(real, replay), tag="generator",
                              steps=self.train_steps())

    # -- replay -------------------------------------------------------------------------------------------------
    def plan(self, real: TensorDict) -> list[tuple[int, int, int]]:
        """``(task, trajectories, length)`` per past task for the current bucket ``real``.

        ``n = r |D| / (1 - r)`` trajectories over the tasks the generator has seen, as evenly as integers allow;
        ``length`` is ``L``, the longest trajectory seen so far (including this bucket's), or the task's own.
        """
        n = replay_count(num_trajectories(real), self.replay_ratio)
        tasks = sorted(self.seen_tasks)
        longest = max([*self.task_lengths.values(), *trajectory_lengths(real).values()])
        if longest > self.max_timestep:
            raise ValueError(f"{self.name}: a trajectory of {longest} steps exceeds max_timestep={self.max_timestep}")
        return [(t, c, longest if self.replay_length == "global" else self.task_lengths[t])
                for t, c in zip(tasks, spread_evenly(n, len(tasks)))]

    def units(self, plan: Sequence[tuple[int, int, int]]) -> TensorDict:
        """The generator calls a plan needs, one row per unit: task, timestep (window start), trajectory, length.

        With window 1 a unit is one state; with window ``W`` it is a window starting at ``0, W, 2W, ..``.
        Trajectory ids are numbered over the whole plan.
        """
        rows_t, rows_j, rows_k, rows_l = [], [], [], []
        traj = 0
        w = self.window
        for task, count, length in plan:
            starts = torch.arange(0, length, w)
            for _ in range(count):
                rows_t.append(torch.full_like(starts, task))
                rows_j.append(starts)
                rows_k.append(torch.full_like(starts, traj))
                rows_l.append(torch.full_like(starts, length))
                traj += 1
        if not rows_t:
            empty = torch.zeros(0, dtype=torch.long)
            return TensorDict({GEN_TASK: empty, TIMESTEP: empty, TRAJECTORY: empty, LENGTH: empty}, batch_size=[0])
        return TensorDict({GEN_TASK: torch.cat(rows_t), TIMESTEP: torch.cat(rows_j), TRAJECTORY: torch.cat(rows_k),
                           LENGTH: torch.cat(rows_l)}, batch_size=[sum(r.numel() for r in rows_t)])

    def generate(self, trainer, learner: Learner, k: int, plan: Sequence[tuple[int, int, int]]) -> TensorDict:
        """Every replayed state of bucket ``k``, labelled by the learner as it stands now (the previous learner).

        Work is split into chunks of :attr:`generation_chunk` units, each seeded from ``(run seed, bucket, chunk)``
        and written to the bucket's folder; a chunk already on disk (a resumed run) is read back instead.
        """
        signature = {"plan": [list(p) for p in plan], "window": self.window, "chunk": self.generation_chunk,
                     "generator": self.generator_file}
        folder = self._bucket_dir(trainer, k)
        done, done_sig = folder / "replay", folder / "replay.json"
        if done.is_dir() and done_sig.is_file() and _read_json(done_sig) == signature:
            return load_tensordict(checked(done))  # a resumed run re-firing this bucket start: the replay is already made
        units = self.units(plan)
        obs_dim = self.obs_dim(trainer, k)
        gen = self.load_generator(trainer, obs_dim).to(learner.device)
        gen.eval()
        work = folder / "replay-chunks"
        work.mkdir(exist_ok=True)
        sig_path = work / "plan.json"
        if not sig_path.is_file() or _read_json(sig_path) != signature:
            shutil.rmtree(work)
            work.mkdir()
            _write_json(sig_path, signature)
        parts = []
        starts = range(0, units.shape[0], self.generation_chunk)
        for c, start in enumerate(tqdm(starts, desc=f"[{self.name}] bucket {k + 1}: replay", unit="chunk",
                                       disable=not _progress(trainer), leave=False)):
            path = work / f"chunk-{c:05d}"
            if path.is_dir():
                parts.append(load_tensordict(checked(path)))
                continue
            chunk = units[start : start + self.generation_chunk]
            with torch.no_grad():
                states = self.generate_chunk(trainer, learner, gen, chunk, seed=self._seed(trainer, "replay", k, c))
                states.set(ACTION, learner.act(states[OBS], states[TASK]))
            save_tensordict(states, path)
            parts.append(states)
        out = torch.cat(parts, 0)
        save_tensordict(out, done)
        _write_json(done_sig, signature)
        shutil.rmtree(work)  # the chunks are in the replay now
        return out

    def generate_chunk(self, trainer, learner, gen: Generator, units: TensorDict, *, seed: int) -> TensorDict:
        """Flat replayed states (observation, task_id, timestep, trajectory) for ``units``, unlabelled."""
        n = units.shape[0]
        # DGR's generator ignores the timestep (its states are i.i.d.); the stored timestep is only the state's slot
        # in the plan, which keeps the budget (n L states) and the buffer layout identical to t-DGR's.
        timestep = units[TIMESTEP] if self.timestep_conditioned else torch.zeros_like(units[TIMESTEP])
        cond = TensorDict({TIMESTEP: timestep.to(gen.device), GEN_TASK: units[GEN_TASK].to(gen.device)},
                          batch_size=[n])
        obs = gen.sample(n, cond, seed=seed)[OBS].float().cpu()
        return self._flatten(obs, units)

    def _flatten(self, obs: torch.Tensor, units: TensorDict) -> TensorDict:
        """Generated units -> flat states; windows are cut at their trajectory's length."""
        if obs.dim() == 2:  # one state per unit
            return TensorDict({OBS: obs, TASK: units[GEN_TASK].clone(), TIMESTEP: units[TIMESTEP].clone(),
                               TRAJECTORY: units[TRAJECTORY].clone()}, batch_size=[obs.shape[0]])
        n, w, _ = obs.shape
        ts = units[TIMESTEP][:, None] + torch.arange(w)[None, :]
        keep = ts < units[LENGTH][:, None]
        rep = lambda x: x[:, None].expand(n, w)[keep]
        return TensorDict({OBS: obs[keep], TASK: rep(units[GEN_TASK]), TIMESTEP: ts[keep],
                           TRAJECTORY: rep(units[TRAJECTORY])}, batch_size=[int(keep.sum())])

    def obs_dim(self, trainer: pl.Trainer, k: int) -> int:
        return int(trainer.datamodule.bucket_data(k)[OBS].shape[-1])

    def replay(self, trainer: pl.Trainer) -> TensorDict | None:
        """This bucket's replay buffer (labelled states), read from the artifact folder."""
        if self.replay_file is None:
            return None
        return load_tensordict(checked(self._dir(trainer) / self.replay_file))

    def batch_sources(self, learner: Learner) -> dict[str, BatchSource]:
        if self.replay_file is None:
            return {}
        if self._source is None or self._source_file != self.replay_file:
            self._source = BatchSource.from_tensordict(self.replay(learner.trainer), weight=self.replay_ratio)
            self._source_file = self.replay_file
        return {f"{self.name}_replay": self._source}

    # -- housekeeping -------------------------------------------------------------------------------------------
    def _prune(self, trainer: pl.Trainer) -> None:
        """Delete artifacts older than the last finished bucket's generator (the checkpoint no longer needs them).

        The finished bucket's replay stays until the next bucket start: ``last.ckpt`` (saved at the finished bucket's
        last epoch) still names it until the new bucket's first epoch is checkpointed, and a run resumed from that
        checkpoint reads it back before the new bucket's start fires again. Its training scratch goes now.
        """
        root = self._dir(trainer)
        if not _rank_zero_work(trainer) or self.generator_bucket < 0:
            return
        keep = self.generator_bucket + 1  # 1-based number of the bucket whose files stay
        for path in root.iterdir():  # generator-bucket-03.ckpt, dynamics-bucket-03.pt, bucket-03/
            match = re.search(r"bucket-(\d+)(\.[A-Za-z]+)?$", path.name)
            if match and int(match.group(1)) < keep:
                shutil.rmtree(path) if path.is_dir() else path.unlink()
        done = root / f"bucket-{keep:02d}"
        if done.is_dir():  # the finished bucket's training scratch and replay chunks are done with
            for path in done.iterdir():
                if path.name != "replay":
                    shutil.rmtree(path) if path.is_dir() else path.unlink()

    # -- replay quality (the thesis' generation-quality figure) -------------------------------------------------
    def _heldout_data(self, trainer: pl.Trainer, task: int) -> TensorDict | None:
        if self.quality_demos <= 0:
            return None
        if task not in self._heldout:
            from configs import load_yaml
            from envs.metaworld import collect_demonstrations

            data: dict[str, Any] = {}
            run = self._run_dir(trainer)
            if run is not None and (run / "config.yaml").is_file():
                data = load_yaml(run / "config.yaml").get("data", {}) or {}
            name = StreamDispatcher.find(trainer).stream.task_names[task]
            td = collect_demonstrations(name, n=self.quality_demos, max_steps=int(data.get("max_steps", 200)),
                                        seed=self.quality_seed + int(data.get("seed", 0)), workers=1,
                                        cache_dir=data.get("cache_dir"), progress=False)
            td = td.clone()
            td.set(TASK, torch.full(td.shape, task, dtype=torch.long))
            self._heldout[task] = td
        return self._heldout[task]

    def quality_data(self, td: TensorDict) -> TensorDict:
        """Held-out real data in the form this method's generator models."""
        return self.to_generator_format(td)

    def measure_quality(self, trainer: pl.Trainer, k: int, obs_dim: int) -> None:
        """After bucket ``k``: the generator's replay quality on held-out demonstrations of every task seen so far."""
        if self.quality_demos <= 0 or any(r["bucket"] == k + 1 for r in self.quality) or not trainer.is_global_zero:
            return  # (rank 0 measures: its state is the one checkpointed)
        gen = self.load_generator(trainer, obs_dim)
        gen.eval()
        names = StreamDispatcher.find(trainer).stream.task_names
        logs: dict[str, float] = {}
        rows = []
        longest = max(self.task_lengths.values()) if self.task_lengths else 0
        for t in self.seen_tasks:
            real = self._heldout_data(trainer, t)
            with torch.no_grad():
                q = gen.replay_quality(self.quality_data(real), seed=self._seed(trainer, "quality", t))
                if self.replay_length == "global":
                    q.update(self.beyond_length_quality(gen, real, self.task_lengths.get(t, longest), longest,
                                                        seed=self._seed(trainer, "beyond", t)))
            q = {m: float(v) for m, v in q.items() if m != "num_samples"}
            rows.append({"bucket": k + 1, "task": t, "task_name": names[t], **q})
            for m, v in q.items():
                logs[f"replay/{m}/task_{t}"] = v
        for m in dict.fromkeys(m for r in rows for m in r):  # averages over the tasks that report the metric
            if m not in ("bucket", "task", "task_name"):
                have = [r[m] for r in rows if m in r]
                logs[f"replay/{m}/average"] = sum(have) / len(have)
        self.quality.extend(rows)
        for logger in trainer.loggers:
            logger.log_metrics(logs, step=trainer.global_step)
            logger.save()
        run = self._run_dir(trainer)
        if trainer.is_global_zero and run is not None:
            from callbacks.replay_plots import plot_replay_quality

            _write_json(run / QUALITY_FILE, {"strategy": self.name, "backbone": self.backbone,
                                             "heldout_demos_per_task": self.quality_demos, "records": self.quality})
            plot_replay_quality(run / QUALITY_PLOT, self.quality, names, title=f"{self.name} ({self.backbone}): "
                                "replay quality on held-out demonstrations")

    def beyond_length_quality(self, gen: Generator, real: TensorDict, own: int, longest: int, *, seed: int,
                              tail: int = 5, samples: int = 256) -> dict[str, float]:
        """What the generator replays at timesteps a task's own demonstrations never reach.

        With ``replay_length: global`` a past task is replayed at every ``j < L`` (``L``: the longest trajectory
        seen so far), but its demonstrations end at success, at ``own <= L`` steps. This samples ``samples`` states
        at ``j`` spread over ``[own, L)`` and measures their energy distance to the task's last real states (the
        last ``tail`` steps of each held-out demonstration), beside the distance of states sampled at those last
        real timesteps (what the quality probe already sees). Only timestep-conditioned generators of single
        states (t-DGR, window 1); ``{}`` otherwise or when ``own >= L``.

        Returns:
            ``beyond_length_energy``, ``last_steps_energy`` and ``beyond_length_steps`` (``L - own``).
        """
        if own >= longest or not gen.cfg.timestep_conditioned or gen.cfg.window != 1:
            return {}
        keys = trajectory_keys(real)
        _, inverse, counts = torch.unique(keys, return_inverse=True, return_counts=True)
        last = real[real[TIMESTEP].long() >= counts[inverse] - tail]
        task = int(real[TASK][0])
        steps = torch.linspace(own, longest - 1, samples).round().long()
        beyond = TensorDict({TIMESTEP: steps, GEN_TASK: torch.full_like(steps, task)}, batch_size=[samples])
        at_last = TensorDict({TIMESTEP: last[TIMESTEP].long(), GEN_TASK: torch.full_like(last[TIMESTEP].long(), task)},
                             batch_size=last.shape)
        raw = last[OBS].float().reshape(last.shape[0], -1).cpu()
        fake_beyond = gen.sample(condition=beyond, seed=derive_seed(seed, "beyond"))[OBS].float().cpu()
        fake_last = gen.sample(condition=at_last, seed=derive_seed(seed, "last"))[OBS].float().cpu()
        from lifelong.generative.quality import energy_distance

        return {"beyond_length_energy": energy_distance(fake_beyond.reshape(samples, -1), raw),
                "last_steps_energy": energy_distance(fake_last.reshape(last.shape[0], -1), raw),
                "beyond_length_steps": float(longest - own)}

    # -- state ----------------------------------------------------------------------------------------------------
    def resume_files(self, state: Mapping[str, Any]) -> list[str]:
        """The generator a resumed run replays from and trains on, and the replay it trains with."""
        return [f for f in (state.get("generator_file"), state.get("replay_file")) if f]

    def state_dict(self) -> dict[str, Any]:
        return {"seen_tasks": list(self.seen_tasks), "task_lengths": {int(k): int(v) for k, v in self.task_lengths.items()},
                "generator_file": self.generator_file, "generator_bucket": self.generator_bucket,
                "replay_file": self.replay_file, "replay_bucket": self.replay_bucket,
                "quality": [dict(r) for r in self.quality]}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.seen_tasks = [int(t) for t in state["seen_tasks"]]
        self.task_lengths = {int(k): int(v) for k, v in state["task_lengths"].items()}
        self.generator_file = state["generator_file"]
        self.generator_bucket = int(state["generator_bucket"])
        self.replay_file = state["replay_file"]
        self.replay_bucket = int(state["replay_bucket"])
        self.quality = [dict(r) for r in state["quality"]]
        self._source = None


class TDGRStrategy(ReplayStrategy):
    """t-DGR (thesis chapter 2, Algorithm 1): states generated at every trajectory timestep ``j = 0 .. L-1``.

    Examples:
        >>> s = TDGRStrategy(replay_ratio=0.9)  # doctest: +SKIP
    """

    name = "tdgr"
    timestep_conditioned = True


class DGRStrategy(ReplayStrategy):
    """DGR (Shin et al. 2017, as the thesis' baseline): the same ``n L`` replayed states, sampled i.i.d."""

    name = "dgr"
    timestep_conditioned = False


class CRILStrategy(ReplayStrategy):
    """CRIL (Gao et al. 2021): a start-state generator plus a dynamics model; replay rolled out with the learner.

    Args:
        dynamics: sizes of the dynamics model ``(s, a) -> s'``: ``hidden``, ``layers`` (if the model takes it),
            ``steps_per_task``, ``warmup_steps``, ``batch_size``, ``lr``.
        **kwargs: as :class:`ReplayStrategy` (the generator is conditioned on the task only, window 1).
    """

    name = "cril"
    timestep_conditioned = False
    DYNAMICS_DEFAULTS: ClassVar[dict[str, Any]] = {"hidden": 512, "layers": 3, "steps_per_task": 10_000,
                                                    "warmup_steps": 50_000, "batch_size": 32, "lr": 1e-4}

    def __init__(self, *, dynamics: Mapping[str, Any] | None = None, **kwargs: Any) -> None:
        cfg = dict(kwargs.get("generator_config") or {})
        if cfg.get("window", 1) != 1:
            raise ConfigError(f"strategy_options.cril.generator_config.window = {cfg['window']!r}: CRIL's generator "
                              "makes start states only (window 1)")
        super().__init__(**kwargs)
        unknown = sorted(set(dynamics or {}) - set(self.DYNAMICS_DEFAULTS))
        if unknown:
            raise ConfigError(f"config key 'strategy_options.cril.dynamics.{unknown[0]}' is unknown "
                              f"(accepted: {', '.join(self.DYNAMICS_DEFAULTS)})")
        self.dynamics_cfg = {**self.DYNAMICS_DEFAULTS, **(dynamics or {})}
        self.dynamics_file: str | None = None
        self._dynamics = None

    def to_generator_format(self, td: TensorDict) -> TensorDict:
        first = td[TIMESTEP] == 0
        return TensorDict({OBS: td[OBS][first].float(), TIMESTEP: torch.zeros(int(first.sum()), dtype=torch.long),
                           GEN_TASK: td[TASK][first].long()}, batch_size=[int(first.sum())])

    def units(self, plan: Sequence[tuple[int, int, int]]) -> TensorDict:
        """One unit per replayed trajectory: its task, length and trajectory id (rolled out from a start state)."""
        tasks = [torch.full((c,), t, dtype=torch.long) for t, c, _ in plan]
        lengths = [torch.full((c,), n, dtype=torch.long) for _, c, n in plan]
        total = sum(c for _, c, _ in plan)
        return TensorDict({GEN_TASK: torch.cat(tasks), TIMESTEP: torch.zeros(total, dtype=torch.long),
                           TRAJECTORY: torch.arange(total), LENGTH: torch.cat(lengths)}, batch_size=[total])

    def generate_chunk(self, trainer, learner, gen, units: TensorDict, *, seed: int) -> TensorDict:
        """Start states from the generator, then ``L`` steps rolled out with the learner and the dynamics model."""
        n = units.shape[0]
        cond = TensorDict({TIMESTEP: torch.zeros(n, dtype=torch.long, device=gen.device),
                           GEN_TASK: units[GEN_TASK].to(gen.device)}, batch_size=[n])
        start = gen.sample(n, cond, seed=seed)[OBS].float()
        if self._dynamics is None:
            self._dynamics = self.load_dynamics(trainer, start.shape[-1], learner).to(learner.device).eval()
        task = units[GEN_TASK].to(learner.device)
        steps = int(units[LENGTH].max())

        def policy(obs: torch.Tensor) -> torch.Tensor:
            return learner.act(obs, task).to(obs.device)

        traj = self._dynamics.rollout(start.to(learner.device), policy, steps, task=task)[OBS].cpu()
        ts = torch.arange(steps)[None, :].expand(n, steps)
        keep = ts < units[LENGTH][:, None]
        rep = lambda x: x[:, None].expand(n, steps)[keep]
        return TensorDict({OBS: traj[keep], TASK: rep(units[GEN_TASK]), TIMESTEP: ts[keep],
                           TRAJECTORY: rep(units[TRAJECTORY])}, batch_size=[int(keep.sum())])

    def generate(self, trainer, learner, k, plan):
        self._dynamics = None  # the model of the last finished bucket, loaded once per generation
        try:
            return super().generate(trainer, learner, k, plan)
        finally:
            self._dynamics = None

    # -- the dynamics model ---------------------------------------------------------------------------------------
    def new_dynamics(self, trainer, learner: Learner, obs_dim: int):
        """A fresh dynamics model ``(s, a, task) -> s'`` (seeded from the run seed)."""
        from lifelong.generative.dynamics import DynamicsModel

        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self._seed(trainer, "dynamics-init"))
            return DynamicsModel(obs_dim, int(learner.hparams.action_dim), int(self.dynamics_cfg["hidden"]),
                                 layers=int(self.dynamics_cfg["layers"]), num_tasks=learner.num_tasks)

    def load_dynamics(self, trainer, obs_dim: int, learner: Learner):
        """The dynamics model of the last finished bucket (refused if it was trained for another run's data)."""
        model = self.new_dynamics(trainer, learner, obs_dim)
        state = read_torch(self._dir(trainer) / self.dynamics_file)
        if state.get("meta") != self.meta(trainer, obs_dim):
            raise ValueError(f"dynamics checkpoint {self.dynamics_file} was trained for {state.get('meta')}, this run "
                             f"needs {self.meta(trainer, obs_dim)}")
        model.load_state_dict(state["model"])
        return model

    def train_models(self, trainer, learner, k: int, real: TensorDict, replay: TensorDict | None) -> None:
        super().train_models(trainer, learner, k, real, replay)
        obs_dim = real[OBS].shape[-1]
        first = self.dynamics_file is None
        model = self.load_dynamics(trainer, obs_dim, learner) if not first else \
            self.new_dynamics(trainer, learner, obs_dim)
        parts = [clipped_transitions(real)]
        if replay is not None and replay.shape[0]:
            parts.append(clipped_transitions(replay))
        data = torch.cat(parts, 0)
        c = self.dynamics_cfg
        steps = int(c["steps_per_task"]) + (int(c["warmup_steps"]) if first else 0)
        done_before = 0 if first else int(c["warmup_steps"]) + int(c["steps_per_task"]) * k  # for the log's x axis
        train_dynamics(model, data, steps=steps, batch_size=int(c["batch_size"]), lr=float(c["lr"]),
                       ckpt=self._bucket_dir(trainer, k) / "dynamics-train.pt",
                       seed=self._seed(trainer, "dynamics", k), device=learner.device, save_every=self.ckpt_every,
                       logger=_RunLoggers.of(trainer),
                       log_prefix=f"{self.name}/dynamics", log_every=int(self.generator_cfg.log_every),
                       log_offset=done_before)
        out = self._dir(trainer) / f"dynamics-bucket-{k + 1:02d}.pt"
        _save_atomic({"model": model.state_dict(), "meta": self.meta(trainer, obs_dim)}, out)

    def on_bucket_end(self, trainer, learner, bucket_index, bucket) -> None:
        super().on_bucket_end(trainer, learner, bucket_index, bucket)
        self.dynamics_file = f"dynamics-bucket-{bucket_index + 1:02d}.pt"

    def resume_files(self, state: Mapping[str, Any]) -> list[str]:
        return [*super().resume_files(state), *([state["dynamics_file"]] if state.get("dynamics_file") else [])]

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "dynamics_file": self.dynamics_file}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        super().load_state_dict(state)
        self.dynamics_file = state["dynamics_file"]


def _save_atomic(obj: Any, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(obj, tmp)
    tmp.replace(path)


def train_dynamics(model: torch.nn.Module, data: TensorDict, *, steps: int, batch_size: int, lr: float, ckpt: Path,
                   seed: int, device: torch.device | str = "cpu", save_every: int = 500, logger: Any = None,
                   log_prefix: str = "dynamics", log_every: int = 50, log_offset: int = 0) -> torch.nn.Module:
    """Train a dynamics model on transitions with Adam, resumable from ``ckpt`` (saved every ``save_every`` steps).

    Batches are drawn from a generator seeded by ``seed`` whose state is saved with the weights, so a resumed
    training draws the batches the uninterrupted one would have. With a ``logger`` (anything with Lightning's
    ``log_metrics``), ``<log_prefix>/loss`` is logged every ``log_every`` steps at step ``log_offset + step``.
    """
    from lifelong.learner import make_adam

    model.to(device)
    model.train()
    opt = make_adam(model.parameters(), lr=lr, betas=(0.9, 0.999), eps=1e-8, weight_decay=0.0)
    g = torch.Generator().manual_seed(int(seed))
    step = 0
    if ckpt.is_file():
        state = read_torch(ckpt)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        g.set_state(state["rng"])
        step = int(state["step"])
    n = data.shape[0]
    if n == 0:
        raise ValueError("the dynamics model has no transitions to train on")
    data = data.to(device)
    if hasattr(model, "fit_normaliser") and step == 0:
        model.fit_normaliser(data, force=True)  # every bucket, on its real and replayed transitions (a resumed
        # training keeps the statistics it started with: they are in the checkpoint)
    while step < steps:
        idx = torch.randint(n, (min(batch_size, n),), generator=g).to(device)
        loss = model.loss(data[idx])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        if logger is not None and step % max(1, int(log_every)) == 0:
            logger.log_metrics({f"{log_prefix}/loss": float(loss.detach()), f"{log_prefix}/step": float(step)},
                               step=int(log_offset) + step)
        if step % save_every == 0 or step == steps:
            _save_atomic({"model": model.state_dict(), "optimizer": opt.state_dict(), "rng": g.get_state(),
                          "step": step}, ckpt)
    model.eval()
    return model
