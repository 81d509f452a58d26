"""t-DGR (thesis chapter 2, Algorithm 1) and DGR: generative replay on bucket events.

The loop, keyed on bucket events only (no task boundary is needed, so BB10 works as is), is the first section of
:class:`ReplayStrategy`:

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
* ``cril`` (:class:`callbacks.replay.cril.CRILStrategy`): a start-state generator plus a dynamics model; a
  trajectory is rolled out from a generated start state with the previous learner.

Every generator is a :class:`lifelong.generative.Generator` (``generator: diffusion | gan``). All random work at a
bucket event is seeded from ``(run seed, bucket)`` and depends only on checkpointed state (the learner, this
strategy's state dict, and files in its artifact folder), so a run killed anywhere ends with the same results:
generation is written in chunks that a resumed run reuses, and generator training resumes from its own
``last.ckpt`` (``lifelong.generative.train_generator``). The state dict holds only counters and paths (relative to
the artifact folder); buffers and generator checkpoints live beside the run's checkpoints.

The other ideas live beside this file: the budget (:mod:`callbacks.replay.budget`), chunked generation
(:mod:`callbacks.replay.generation`), the quality probe (:mod:`callbacks.replay.quality`), the artifact folder and
its pruning (:mod:`callbacks.replay.artifacts`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import fields
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Literal

import lightning.pytorch as pl
import torch
from tensordict import TensorDict

from callbacks.replay import artifacts, quality
from callbacks.replay import priority as by_drift
from callbacks.replay.budget import (
    check_ratio,
    num_trajectories,
    replay_count,
    spread_evenly,
    trajectory_lengths,
)
from callbacks.replay.generation import (
    finished_replay,
    flatten_units,
    generate_in_chunks,
    window_units,
)
from callbacks.replay.trainer import (
    RunLoggers,
    accelerator,
    barrier,
    precision_context,
    rank_zero_work,
    run_precision,
    show_progress,
)
from configs import ConfigError, UsageError, check_choice, int_option, to_dict
from configs.integrity import checked
from configs.keys import ACTION, OBS, TASK, TIMESTEP, TRAJECTORY
from lifelong.data import BatchSource, derive_seed, load_tensordict
from lifelong.strategy import Strategy, StreamDispatcher
from lifelong.stream import Stream, StreamBucket

if TYPE_CHECKING:
    from lifelong.generative import Generator
    from lifelong.learner import Learner

REPLAY_LENGTHS: tuple[str, ...] = ("global", "per_task")
BACKBONES: tuple[str, ...] = ("diffusion", "gan")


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
        priority: how the replay budget is dealt out over the past tasks: ``"uniform"`` (the thesis: evenly) or
            ``"drift"``, by how far the learner has drifted on each (:mod:`callbacks.replay.priority`).
        priority_temperature: the softmax temperature of ``"drift"`` (large: nearly even).
        priority_states: generated states per task in the drift probe.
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
        priority: Literal["uniform", "drift"] = "uniform",
        priority_temperature: float = 1.0,
        priority_states: int = 256,
    ) -> None:
        from lifelong.generative import GeneratorConfig

        self.replay_ratio = check_ratio(replay_ratio)
        self.backbone = check_choice(str(generator), BACKBONES, what="generator")
        self.replay_length = check_choice(str(replay_length), REPLAY_LENGTHS, what="replay_length")
        self.max_timestep = int_option(self.name, "max_timestep", max_timestep, low=1)
        self.quality_demos = int_option(self.name, "quality_demos", quality_demos, low=0)
        self.quality_seed = int_option(self.name, "quality_seed", quality_seed, low=0)
        self.generation_chunk = int_option(self.name, "generation_chunk", generation_chunk, low=1)
        self.generator_checkpoint = generator_checkpoint
        self.ckpt_every = int_option(self.name, "generator_ckpt_every", generator_ckpt_every, low=1)
        self.generator_cfg = self._make_config(GeneratorConfig, generator_config, "generator_config")
        self.priority, self.priority_temperature, self.priority_states = by_drift.check_priority(
            priority, priority_temperature, priority_states)
        # -- checkpointed state (small): what the generator has seen, where its files are ------------------------
        self.seen_tasks: list[int] = []
        self.task_lengths: dict[int, int] = {}
        self.generator_file: str | None = None  # relative to the artifact folder
        self.generator_bucket = -1  # last bucket whose generator training finished
        self.replay_file: str | None = None
        self.replay_bucket = -1
        self.quality: list[dict[str, Any]] = []
        self.priority_file: str | None = None  # the drift probes after the last finished bucket
        self.priority_log: list[dict[str, Any]] = []  # per bucket start: drift, weights and counts per task
        # -- in memory only ------------------------------------------------------------------------------------
        self._source: BatchSource | None = None
        self._source_file: str | None = None
        self._heldout: dict[int, TensorDict] = {}

    # == Algorithm 1 ===============================================================================================
    # -- bucket events ------------------------------------------------------------------------------------------
    def on_bucket_start(self, trainer: pl.Trainer, learner: Learner, bucket_index: int, bucket: StreamBucket) -> None:
        self._source, self._source_file = None, None
        self._prune(trainer)
        if self.generator_file is None or self.replay_ratio == 0.0:
            self.replay_file, self.replay_bucket = None, -1
            return
        real = trainer.datamodule.bucket_data(bucket_index)
        plan = self.plan(real, self.replay_weights(trainer, learner, bucket_index))
        if sum(c for _, c, _ in plan) == 0:
            self.replay_file, self.replay_bucket = None, -1
            return
        rel = f"bucket-{bucket_index + 1:02d}/replay"
        if rank_zero_work(trainer):
            replay = self.generate(trainer, learner, bucket_index, plan)
            if trainer.is_global_zero:
                print(f"[{self.name}] bucket {bucket_index + 1}: replayed {replay.shape[0]} states "
                      f"({sum(c for _, c, _ in plan)} trajectories of tasks {[t for t, _, _ in plan]}, "
                      f"lengths {sorted({n for _, _, n in plan})})", flush=True)
        barrier(trainer)
        self.replay_file, self.replay_bucket = rel, bucket_index

    def on_bucket_end(self, trainer: pl.Trainer, learner: Learner, bucket_index: int, bucket: StreamBucket) -> None:
        real = trainer.datamodule.bucket_data(bucket_index)
        replay = self.replay(trainer) if self.replay_bucket == bucket_index else None
        if rank_zero_work(trainer):
            self.train_models(trainer, learner, bucket_index, real, replay)
        barrier(trainer)
        self.generator_file = f"generator-bucket-{bucket_index + 1:02d}.ckpt"
        self.generator_bucket = bucket_index
        for t, n in trajectory_lengths(real).items():
            self.task_lengths[t] = max(self.task_lengths.get(t, 0), n)
        self.seen_tasks = sorted(set(self.seen_tasks) | set(self.task_lengths))
        if self.priority == "drift":
            self.update_probes(trainer, learner, bucket_index, real)
        self.measure_quality(trainer, bucket_index, real[OBS].shape[-1])

    def train_models(self, trainer, learner, k: int, real: TensorDict, replay: TensorDict | None) -> None:
        """Bucket end: train the generator on real plus replay (subclasses add their own models)."""
        obs_dim = real[OBS].shape[-1]
        gen = self.load_generator(trainer, obs_dim) if self.generator_file else \
            self.new_generator(trainer, learner, obs_dim)
        self._train_generator(trainer, learner, k, gen, self.generator_data(real, replay), tag="generator",
                              steps=self.train_steps())

    # -- replay -------------------------------------------------------------------------------------------------
    def plan(self, real: TensorDict, weights: Mapping[int, float] | None = None) -> list[tuple[int, int, int]]:
        """``(task, trajectories, length)`` per past task for the current bucket ``real``.

        ``n = r |D| / (1 - r)`` trajectories over the tasks the generator has seen, as evenly as integers allow, or
        by ``weights`` (task -> weight, :meth:`replay_weights`) when given; ``length`` is ``L``, the longest
        trajectory seen so far (including this bucket's), or the task's own.
        """
        n = replay_count(num_trajectories(real), self.replay_ratio)
        tasks = sorted(self.seen_tasks)
        longest = max([*self.task_lengths.values(), *trajectory_lengths(real).values()])
        if longest > self.max_timestep:
            raise ValueError(f"{self.name}: a trajectory of {longest} steps exceeds max_timestep={self.max_timestep}")
        counts = (spread_evenly(n, len(tasks)) if weights is None
                  else [by_drift.allocate(n, weights)[t] for t in tasks])
        return [(t, c, longest if self.replay_length == "global" else self.task_lengths[t])
                for t, c in zip(tasks, counts)]

    # -- prioritised replay (callbacks/replay/priority.py) ------------------------------------------------------
    def replay_weights(self, trainer: pl.Trainer, learner: Learner, k: int) -> dict[int, float] | None:
        """Bucket start ``k``: the weights of the past tasks in the replay budget (None: evenly, the thesis)."""
        if self.priority != "drift" or self.priority_file is None:
            return None
        probes = by_drift.unpack(torch.load(checked(self._dir(trainer) / self.priority_file), weights_only=True))
        probes = {t: probes[t] for t in self.seen_tasks if t in probes}
        drift = by_drift.drift(learner.act, probes)
        weights = by_drift.priority_weights(drift, self.priority_temperature)
        n = replay_count(num_trajectories(trainer.datamodule.bucket_data(k)), self.replay_ratio)
        counts = by_drift.allocate(n, weights)
        names = StreamDispatcher.find(trainer).stream.task_names
        row = {"bucket": k + 1, "drift": {names[t]: drift[t] for t in drift},
               "weights": {names[t]: weights[t] for t in weights},
               "trajectories": {names[t]: counts[t] for t in counts}}
        self.priority_log = [r for r in self.priority_log if r["bucket"] != k + 1] + [row]
        run = self._run_dir(trainer)
        if trainer.is_global_zero and run is not None:
            artifacts.write_json(run / "replay_priority.json", {"strategy": self.name, "priority": self.priority,
                                                                "temperature": self.priority_temperature,
                                                                "buckets": self.priority_log})
        if trainer.is_global_zero:
            print(f"[{self.name}] bucket {k + 1}: replay weights by drift: "
                  f"{by_drift.describe(weights, counts, names)}", flush=True)
            for logger in trainer.loggers:
                logger.log_metrics({f"{self.name}/priority/{names[t]}": w for t, w in weights.items()},
                                   step=trainer.global_step)
        return weights

    def update_probes(self, trainer: pl.Trainer, learner: Learner, k: int, real: TensorDict) -> None:
        """Bucket end ``k``: fresh drift probes for the bucket's tasks (states from the new generator, labelled by
        the learner as it stands now), the previous ones kept for the other tasks; written once, seeded."""
        name = f"priority-bucket-{k + 1:02d}.pt"
        path = self._dir(trainer) / name
        if rank_zero_work(trainer) and not path.is_file():
            previous = ({} if self.priority_file is None else by_drift.unpack(
                torch.load(checked(self._dir(trainer) / self.priority_file), weights_only=True)))
            gen = self.load_generator(trainer, int(real[OBS].shape[-1])).to(learner.device)
            gen.eval()
            fresh = {}
            for t in sorted(int(x) for x in torch.unique(real[TASK]).tolist()):
                length = self.task_lengths[t]
                units = self.units([(t, -(-self.priority_states // length), length)])
                seed = self._seed(trainer, "priority", k, t)
                with torch.no_grad(), precision_context(trainer):
                    states = self.generate_chunk(trainer, learner, gen, units, seed=seed)
                    pick = torch.randperm(states.shape[0], generator=torch.Generator().manual_seed(seed))
                    states = states[pick[: self.priority_states]]
                    fresh[t] = TensorDict({OBS: states[OBS], TASK: states[TASK],
                                           ACTION: learner.act(states[OBS], states[TASK])}, batch_size=states.shape)
            artifacts.save_atomic(by_drift.pack(by_drift.merge_probes(previous, fresh)), path)
        barrier(trainer)
        self.priority_file = name

    def units(self, plan: Sequence[tuple[int, int, int]]) -> TensorDict:
        """The generator calls a plan needs (:func:`callbacks.replay.generation.window_units`)."""
        return window_units(plan, self.window)

    def generate(self, trainer, learner: Learner, k: int, plan: Sequence[tuple[int, int, int]]) -> TensorDict:
        """Every replayed state of bucket ``k``, labelled by the learner as it stands now (the previous learner).

        Work is split into chunks of :attr:`generation_chunk` units, each seeded from ``(run seed, bucket, chunk)``
        and written to the bucket's folder; a chunk already on disk (a resumed run) is read back instead.
        """
        signature = {"plan": [list(p) for p in plan], "window": self.window, "chunk": self.generation_chunk,
                     "generator": self.generator_file}
        folder = self._bucket_dir(trainer, k)
        done = finished_replay(folder, signature)
        if done is not None:
            return done  # a resumed run re-firing this bucket start: the replay is already made
        units = self.units(plan)
        obs_dim = self.obs_dim(trainer, k)
        gen = self.load_generator(trainer, obs_dim).to(learner.device)
        gen.eval()

        def make(chunk: TensorDict, c: int) -> TensorDict:
            with torch.no_grad(), precision_context(trainer):
                states = self.generate_chunk(trainer, learner, gen, chunk, seed=self._seed(trainer, "replay", k, c))
                states.set(ACTION, learner.act(states[OBS], states[TASK]))  # labelled by the previous learner
            return states

        return generate_in_chunks(folder, signature, units, chunk=self.generation_chunk, make=make,
                                  desc=f"[{self.name}] bucket {k + 1}: replay", progress=show_progress(trainer))

    def generate_chunk(self, trainer, learner, gen: Generator, units: TensorDict, *, seed: int) -> TensorDict:
        """Flat replayed states (observation, task_id, timestep, trajectory) for ``units``, unlabelled."""
        n = units.shape[0]
        # DGR's generator ignores the timestep (its states are i.i.d.); the stored timestep is only the state's slot
        # in the plan, which keeps the budget (n L states) and the buffer layout identical to t-DGR's.
        timestep = units[TIMESTEP] if self.timestep_conditioned else torch.zeros_like(units[TIMESTEP])
        cond = TensorDict({TIMESTEP: timestep.to(gen.device), TASK: units[TASK].to(gen.device)},
                          batch_size=[n])
        obs = gen.sample(n, cond, seed=seed)[OBS].float().cpu()
        return flatten_units(obs, units)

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

    # == the pieces the loop uses =================================================================================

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

    def resolved_options(self, options: Mapping[str, Any]) -> dict[str, Any]:
        """The options with the generator's every setting written out (the thesis' defaults included)."""
        return {**options, "generator_config": to_dict(self.generator_cfg)}

    # -- set-up: refuse an incompatible starting generator before any training --------------------------------
    def check_run(self, stream: Stream, *, max_steps: int) -> None:
        """Refuse demonstrations longer than the generator is built for, and a ``generator_checkpoint`` that does
        not fit this run (every identity key but the observation size, which needs the data)."""
        if max_steps > self.max_timestep:
            raise ConfigError(f"data.max_steps={max_steps} exceeds strategy_options.{self.name}.max_timestep="
                              f"{self.max_timestep}, the longest trajectory its generator is built for; raise it "
                              f"with --set strategy_options.{self.name}.max_timestep={max_steps}")
        self.check_generator_checkpoint(self.identity_for(stream))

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

        steps = TensorDict({OBS: td[OBS].float(), TIMESTEP: td[TIMESTEP].long(), TASK: td[TASK].long(),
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
        gen = train_generator(gen, data, steps=steps, ckpt_dir=work, seed=self._seed(trainer, tag, "train", k),
                              accelerator=accelerator(learner), progress=show_progress(trainer),
                              ckpt_every=self.ckpt_every, log_prefix=f"{self.name}/{tag}",
                              logger=RunLoggers.of(trainer), precision=run_precision(trainer))
        return gen.save(self._dir(trainer) / f"{tag}-bucket-{k + 1:02d}.ckpt")  # weights and identity, atomically

    # -- housekeeping -------------------------------------------------------------------------------------------
    def _prune(self, trainer: pl.Trainer) -> None:
        """Delete artifacts the checkpoint no longer needs (:func:`callbacks.replay.artifacts.prune`)."""
        root = self._dir(trainer)
        if not rank_zero_work(trainer) or self.generator_bucket < 0:
            return
        artifacts.prune(root, self.generator_bucket)

    # -- replay quality (the thesis' generation-quality figure) -------------------------------------------------
    def _heldout_data(self, trainer: pl.Trainer, task: int) -> TensorDict | None:
        if self.quality_demos <= 0:
            return None
        if task not in self._heldout:
            name = StreamDispatcher.find(trainer).stream.task_names[task]
            self._heldout[task] = quality.heldout_demonstrations(self._run_dir(trainer), name, task,
                                                                 demos=self.quality_demos, seed=self.quality_seed)
        return self._heldout[task]

    def quality_data(self, td: TensorDict) -> TensorDict:
        """Held-out real data in the form this method's generator models."""
        return self.to_generator_format(td)

    def measure_quality(self, trainer: pl.Trainer, k: int, obs_dim: int) -> None:
        """After bucket ``k``: the generator's replay quality on held-out demonstrations of every task seen so far
        (:mod:`callbacks.replay.quality`)."""
        if self.quality_demos <= 0 or any(r["bucket"] == k + 1 for r in self.quality) or not trainer.is_global_zero:
            return  # (rank 0 measures: its state is the one checkpointed)
        gen = self.load_generator(trainer, obs_dim)
        gen.eval()
        names = StreamDispatcher.find(trainer).stream.task_names
        with precision_context(trainer):  # the replay's own sampling
            rows = quality.probe(gen, self.seen_tasks, bucket=k + 1, names=names,
                                 heldout=lambda t: self._heldout_data(trainer, t), model_format=self.quality_data,
                                 lengths=self.task_lengths, beyond_length=self.replay_length == "global",
                                 seed=lambda *parts: self._seed(trainer, *parts))
        logs = quality.quality_logs(rows)
        self.quality.extend(rows)
        for logger in trainer.loggers:
            logger.log_metrics(logs, step=trainer.global_step)
            logger.save()
        run = self._run_dir(trainer)
        if trainer.is_global_zero and run is not None:
            quality.write_quality(run, self.quality, names, strategy=self.name, backbone=self.backbone,
                                  demos=self.quality_demos)

    # -- state ----------------------------------------------------------------------------------------------------
    def resume_files(self, state: Mapping[str, Any]) -> list[str]:
        """The generator a resumed run replays from and trains on, and the replay it trains with."""
        return [f for f in (state.get("generator_file"), state.get("replay_file"), state.get("priority_file")) if f]

    def state_dict(self) -> dict[str, Any]:
        return {"seen_tasks": list(self.seen_tasks),
                "task_lengths": {int(k): int(v) for k, v in self.task_lengths.items()},
                "generator_file": self.generator_file, "generator_bucket": self.generator_bucket,
                "replay_file": self.replay_file, "replay_bucket": self.replay_bucket,
                "quality": [dict(r) for r in self.quality], "priority_file": self.priority_file,
                "priority_log": [dict(r) for r in self.priority_log]}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.seen_tasks = [int(t) for t in state["seen_tasks"]]
        self.task_lengths = {int(k): int(v) for k, v in state["task_lengths"].items()}
        self.generator_file = state["generator_file"]
        self.generator_bucket = int(state["generator_bucket"])
        self.replay_file = state["replay_file"]
        self.replay_bucket = int(state["replay_bucket"])
        self.quality = [dict(r) for r in state["quality"]]
        self.priority_file = state.get("priority_file")  # (absent from runs made before prioritised replay)
        self.priority_log = [dict(r) for r in state.get("priority_log", [])]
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
