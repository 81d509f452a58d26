"""The one training loop of side models: a fixed number of steps with a nested Lightning Trainer, resumable bit
for bit. ``train_generator`` runs it for a generator, :func:`lifelong.generative.dynamics.train_dynamics` for CRIL's
dynamics model.

Made to be called from inside a callback of another running Trainer (the learner's, at bucket events):

* step ``i``'s batch (rows, and for a generator its diffusion noise and diffusion steps, or GAN latents and
  gradient-penalty mixing weights) comes from a generator seeded by ``(seed, i)``, never from the global RNG; the
  global RNG states (torch, CUDA, numpy, random) are restored afterwards, so the outer run's random stream is
  untouched;
* the inner Trainer has no logger, no checkpoint callback and a single-device strategy; it never seeds, and
  Lightning's ``rank_zero_only.rank`` is restored afterwards (an outer DDP rank stays itself); losses go to the
  ``logger`` given, under ``log_prefix``, at the model's total step count (``steps_trained``);
* ``ckpt_dir/last.ckpt`` is written atomically every ``ckpt_every`` steps and at the end, with the optimiser
  state and how many of the ``steps`` are done; a call that finds it resumes from it (a kill at any moment loses
  at most ``ckpt_every`` steps and ends with bit-identical weights), and one that finds it finished just loads it.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import torch
from lightning.pytorch.strategies import SingleDeviceStrategy
from lightning.pytorch.utilities import rank_zero_only
from lightning.pytorch.utilities.seed import isolate_rng
from tensordict import TensorDict

from callbacks.checkpoint import AtomicCheckpointIO
from configs.keys import OBS, TASK, TIMESTEP
from configs.run import quiet_nested_trainer
from lifelong.data import buffer_rows, derive_seed, make_buffer
from lifelong.generative.module import Generator
from lifelong.generative.windows import task_column

CKPT_NAME = "last.ckpt"


class SeededSteps:
    """The batches of steps ``start..steps-1``, step ``i``'s from :meth:`batch_at` ``(i)`` alone, so any step's
    batch is the same whenever it is drawn (a resumed loop draws what the uninterrupted one would have)."""

    def __init__(self, *, seed: int, start: int, steps: int) -> None:
        self.seed, self.start, self.steps = int(seed), int(start), int(steps)

    def batch_at(self, i: int) -> TensorDict:
        raise NotImplementedError

    def __len__(self) -> int:
        return self.steps - self.start

    def __iter__(self):
        for i in range(self.start, self.steps):
            yield self.batch_at(i)


class RowBatches(SeededSteps):
    """Step ``i`` takes ``rows`` rows of ``data`` (with replacement) drawn by a generator seeded by
    ``(seed, name, i)``."""

    def __init__(self, data: TensorDict, *, rows: int, seed: int, start: int, steps: int, name: str) -> None:
        super().__init__(seed=seed, start=start, steps=steps)
        self.data, self.rows, self.name = data, min(int(rows), data.shape[0]), name

    def batch_at(self, i: int) -> TensorDict:
        g = torch.Generator().manual_seed(derive_seed(self.seed, self.name, i))
        return self.data[torch.randint(0, self.data.shape[0], (self.rows,), generator=g)]


class StepBatches(SeededSteps):
    """A generator's batches: step ``i`` draws its rows (with replacement) from a TorchRL TensorDict replay buffer
    holding ``data``, and all its noise, from a generator seeded by ``(seed, i)``."""

    def __init__(self, generator: Generator, data: TensorDict, *, seed: int, start: int, steps: int) -> None:
        super().__init__(seed=seed, start=start, steps=steps)
        self.buffer, self.size = make_buffer(data), data.shape[0]
        cfg = generator.cfg
        self.backbone, self.batch = cfg.backbone, cfg.batch_size
        self.rows = cfg.batch_size * (cfg.n_critic if cfg.backbone == "gan" else 1)
        self.noise_shape = (cfg.window, generator.obs_dim)
        self.T, self.noise_dim, self.flat = cfg.diffusion_steps, cfg.gan_noise_dim, cfg.window * generator.obs_dim

    def batch_at(self, i: int) -> TensorDict:
        g = torch.Generator().manual_seed(derive_seed(self.seed, "generator-step", i))
        idx = torch.randint(0, self.size, (self.rows,), generator=g)
        b = buffer_rows(self.buffer, idx)
        if self.backbone == "diffusion":
            b.set("noise", torch.randn((self.rows, *self.noise_shape), generator=g))
            b.set("diffusion_step", torch.randint(0, self.T, (self.rows,), generator=g))
        else:
            b.set("z", torch.randn(self.rows, self.noise_dim, generator=g))
            b.set("alpha", torch.rand(self.rows, 1, generator=g))
            b.set("z_gen", torch.randn(self.rows, self.noise_dim, generator=g))
        return b


class _SideCheckpoint(pl.Callback):
    """Writes ``last.ckpt`` atomically every ``every`` steps and at the end, after the rows ``logger`` holds in
    memory (so a resume from it has them on disk); restores optimiser states."""

    def __init__(self, path: Path | None, *, key: str, steps: int, seed: int, start: int, every: int,
                 num_samples: int, optimizer_states: list[dict] | None, logger: Any = None) -> None:
        self.path, self.key, self.steps, self.seed, self.every = path, key, steps, seed, max(1, int(every))
        self.logger = logger
        self.done, self.num_samples = start, num_samples
        self.optimizer_states = optimizer_states

    def on_train_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if self.optimizer_states:
            for opt, state in zip(trainer.optimizers, self.optimizer_states):
                opt.load_state_dict(state)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self.done += 1
        if self.done % self.every == 0 and self.done < self.steps:
            self.write(trainer)

    def on_train_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if self.done >= self.steps:
            self.write(trainer)

    def on_save_checkpoint(self, trainer, pl_module, checkpoint: dict[str, Any]) -> None:
        checkpoint[self.key] = {"steps": self.steps, "done": self.done, "seed": self.seed,
                                  "num_samples": self.num_samples}

    def write(self, trainer: pl.Trainer) -> None:
        if self.path is not None:
            if self.logger is not None:
                self.logger.save()
            trainer.save_checkpoint(self.path, weights_only=False)  # atomic: the Trainer's AtomicCheckpointIO


def _device(accelerator: str, module: pl.LightningModule) -> torch.device:
    if accelerator == "auto":
        if module.obs_mean.device.type != "cpu":
            return module.obs_mean.device
        accelerator = "cuda" if torch.cuda.is_available() else "cpu"
    if accelerator in ("cuda", "gpu"):
        if not torch.cuda.is_available():
            raise ValueError("accelerator 'cuda' asked for, but CUDA is not available; accepted here: cpu, auto")
        return torch.device("cuda", torch.cuda.current_device())  # an outer DDP rank has set its own device
    if accelerator == "cpu":
        return torch.device("cpu")
    raise ValueError(f"accelerator {accelerator!r}; accepted: auto, cpu, cuda")


def prepare_data(generator: Generator, data: TensorDict) -> TensorDict:
    """The keys a generator trains on, validated, on the CPU."""
    data = generator.check_batch(data)
    keys = [OBS] + [k for k in (TIMESTEP, TASK) if k in data]
    return data.select(*keys).to("cpu")


def train_generator(
    generator: Generator,
    data: TensorDict,
    *,
    steps: int,
    ckpt_dir: str | Path,
    seed: int,
    accelerator: str = "auto",
    progress: bool = True,
    logger: Any = None,
    log_prefix: str = "generator",
    ckpt_every: int = 1000,
    precision: str = "32-true",
) -> Generator:
    """Train ``generator`` for ``steps`` optimisation steps on ``data``.

    Args:
        generator: the generator (trained in place and returned). Its normaliser is refitted on ``data`` (a
            resumed call keeps the one it started with); the range used to clip predicted x0 is widened to
            ``data``'s.
        data: TensorDict with the :meth:`Generator.loss` keys (e.g. :func:`make_windows` output, or real plus
            replayed states).
        steps: optimisation steps (GAN: generator steps, each after ``n_critic`` critic steps).
        ckpt_dir: where ``last.ckpt`` lives (one folder per call site, e.g. per bucket).
        seed: seeds every batch and all noise, ``(seed, step)``.
        accelerator: ``"auto"`` (the generator's device if it is not on the CPU, else CUDA when available),
            ``"cpu"`` or ``"cuda"``.
        progress: show Lightning's progress bar.
        logger: a Lightning logger (or None) receiving ``<log_prefix>/loss`` every ``cfg.log_every`` steps, at
            the generator's total step count.
        log_prefix: metric name prefix.
        ckpt_every: steps between checkpoints.
        precision: a Lightning precision (the run's ``trainer.precision``: ``bf16-mixed`` trains under bfloat16
            autocast, the weights and Adam's state staying float32).

    Returns:
        The trained generator, on the training device, in eval mode.

    Raises:
        ValueError: ``ckpt_dir`` holds a checkpoint of a different call (other ``steps`` or ``seed``).
    """
    data = prepare_data(generator, data)
    if data.shape[0] == 0:
        raise ValueError("train_generator got no data")

    def fresh() -> None:
        generator.to("cpu")
        # every call: this bucket's real states and all replay (per task for normalise='task')
        generator.fit_normaliser(data[OBS], task_column(data), force=True)
        generator.update_range(data[OBS])

    return fit_steps(generator, lambda start: StepBatches(generator, data, seed=seed, start=start, steps=steps),
                     steps=steps, ckpt_dir=ckpt_dir, seed=seed, num_samples=data.shape[0], key="train_generator",
                     accelerator=accelerator, progress=progress, logger=logger, log_prefix=log_prefix,
                     ckpt_every=ckpt_every, fresh=fresh, precision=precision)


def fit_steps(
    module: pl.LightningModule,
    batches: Callable[[int], SeededSteps],
    *,
    steps: int,
    ckpt_dir: str | Path | None,
    seed: int,
    num_samples: int,
    key: str,
    accelerator: str = "auto",
    progress: bool = False,
    logger: Any = None,
    log_prefix: str = "side",
    ckpt_every: int = 1000,
    fresh: Callable[[], None] | None = None,
    precision: str = "32-true",
) -> pl.LightningModule:
    """Train a side model (a LightningModule with ``obs_mean``, ``train_logger`` and ``log_prefix``) for ``steps``
    optimisation steps on ``batches(start)``: the one loop of the module docstring.

    Args:
        module: trained in place and returned, on the training device, in eval mode.
        batches: the batches of steps ``start..steps-1`` for a start step.
        steps: optimisation steps.
        ckpt_dir: where ``last.ckpt`` lives (one folder per call site), or None for no checkpoint and no resume.
        seed, num_samples: kept in the checkpoint; a checkpoint of other ``steps`` or ``seed`` is refused.
        key: the checkpoint entry holding the loop's progress (one per kind of side model).
        accelerator: ``"auto"`` (the module's device if it is not on the CPU, else CUDA when available), ``"cpu"``
            or ``"cuda"``.
        progress: show Lightning's progress bar.
        logger, log_prefix: a Lightning logger (or None) the module logs its losses to, under ``log_prefix``.
        ckpt_every: steps between checkpoints.
        fresh: called when the loop starts at step 0 (not on a resume), e.g. to fit the module's normaliser.
        precision: a Lightning precision for the loop (``32-true``, or ``bf16-mixed`` for bfloat16 autocast).

    Raises:
        ValueError: ``ckpt_dir`` holds a checkpoint of a different call (other ``steps`` or ``seed``).
    """
    if steps < 0:
        raise ValueError(f"steps must be >= 0, got {steps}")
    path = None
    if ckpt_dir is not None:
        Path(ckpt_dir).mkdir(parents=True, exist_ok=True)
        path = Path(ckpt_dir) / CKPT_NAME
    device = _device(accelerator, module)
    start, opt_states = 0, None
    if path is not None and path.exists():
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
        info = ckpt.get(key)
        if info is None:
            raise ValueError(f"{path} is not a {key} checkpoint")
        if info["steps"] != steps or info["seed"] != seed:
            raise ValueError(f"{path} is from a call with steps={info['steps']}, seed={info['seed']}; this call "
                             f"has steps={steps}, seed={seed} (use another ckpt_dir)")
        if info["num_samples"] != num_samples:
            warnings.warn(f"{path} was trained on {info['num_samples']} samples, this call gives "
                          f"{num_samples}: resuming anyway", stacklevel=3)
        module.load_state_dict(ckpt["state_dict"])
        start, opt_states = int(info["done"]), ckpt.get("optimizer_states")
        if start >= steps:
            return module.to(device).eval()
    elif fresh is not None:
        fresh()
    if steps == 0:
        return module.to(device).eval()
    saver = _SideCheckpoint(path, key=key, steps=steps, seed=seed, start=start, every=ckpt_every,
                            num_samples=num_samples, optimizer_states=opt_states, logger=logger)
    rank = getattr(rank_zero_only, "rank", 0)
    module.train_logger, module.log_prefix = logger, log_prefix
    try:
        with quiet_nested_trainer(), isolate_rng(include_cuda=torch.cuda.is_available()), \
                torch.inference_mode(False), torch.enable_grad():
            trainer = pl.Trainer(
                accelerator="cuda" if device.type == "cuda" else "cpu",
                strategy=SingleDeviceStrategy(device=device),
                devices=1,
                num_nodes=1,
                max_epochs=1,
                max_steps=-1,
                logger=False,
                enable_checkpointing=False,
                enable_progress_bar=progress,
                enable_model_summary=False,
                num_sanity_val_steps=0,
                limit_val_batches=0,
                callbacks=[saver],
                default_root_dir=str(ckpt_dir) if ckpt_dir is not None else None,
                use_distributed_sampler=False,
                reload_dataloaders_every_n_epochs=0,
                precision=precision,
                plugins=[AtomicCheckpointIO(keep_previous=False)],
            )
            trainer.fit(module, train_dataloaders=batches(start))
    finally:
        rank_zero_only.rank = rank
        module.train_logger = None
    if saver.done < steps:
        raise RuntimeError(f"side model training ({key}) stopped at step {saver.done} of {steps}")
    return module.to(device).eval()
