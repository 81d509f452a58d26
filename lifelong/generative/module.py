"""``Generator``: the LightningModule behind generative replay (thesis ch. 2; appendix A.1/A.2).

Its public face is small: :meth:`Generator.loss` on a batch, :meth:`Generator.sample` returning a TensorDict,
:meth:`Generator.replay_quality` for the generation-quality curve, and checkpoints that know which benchmark and
observation size they belong to. The diffusion process (:class:`~lifelong.generative.diffusion.GaussianDiffusion`)
is kept apart from the denoiser (:class:`~lifelong.generative.unet.TemporalUnet`); the WGAN-GP backbone
(:mod:`lifelong.generative.gan`) plugs into the same face.

Batches are TensorDicts with ``"observation"`` (``[B, obs_dim]`` for window 1, else ``[B, W, obs_dim]``),
``"timestep"`` ``[B]`` (0-based; the window's first frame) and ``"task_id"`` ``[B]`` (:mod:`configs.keys`).
Training batches built by :func:`~lifelong.generative.train.train_generator` also carry their noise (diffusion:
``"noise"``, ``"diffusion_step"``; GAN: ``"z"``, ``"alpha"``, ``"z_gen"``) drawn from a generator seeded by
``(seed, step)``, so training never reads the global RNG and a resumed run is bit-identical.
"""

from __future__ import annotations

import copy
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from configs.keys import OBS, TASK, TIMESTEP
from lifelong.data import derive_seed
from lifelong.generative.config import GeneratorConfig
from lifelong.generative.diffusion import GaussianDiffusion
from lifelong.generative.gan import Critic, GANGenerator, gradient_penalty
from lifelong.generative.quality import energy_distance, nearest_neighbour_distance
from lifelong.generative.unet import TemporalUnet
from lifelong.generative.windows import task_column

_CORE_META = ("obs_dim", "num_tasks", "max_timestep", "window")


def _same(a: Any, b: Any) -> bool:
    def norm(v):
        return list(v) if isinstance(v, tuple) else v
    return norm(a) == norm(b)


class Generator(pl.LightningModule):
    """A conditional generator of states s_j (or windows of frames), diffusion or WGAN-GP.

    Args:
        cfg: a :class:`GeneratorConfig` (or a dict of its options).
        obs_dim: state size (39 on Meta-World).
        num_tasks: task one-hot size.
        max_timestep: timesteps j must lie in ``[0, max_timestep)`` (200 on Meta-World).
        meta: free-form identity saved in checkpoints and checked by :meth:`check_compatible`,
            e.g. ``{"benchmark": "cw10", "tasks": [...]}``.

    Examples:
        >>> cfg = GeneratorConfig(diffusion_steps=10, sampler="ddim", sample_steps=5, unet_dim=8)
        >>> g = Generator(cfg, obs_dim=3, num_tasks=2, max_timestep=50)
        >>> g.fit_normaliser(torch.randn(100, 3))
        >>> cond = TensorDict({"timestep": torch.arange(4), "task_id": torch.tensor([0, 1, 0, 1])}, batch_size=[4])
        >>> g.sample(condition=cond, seed=0)["observation"].shape
        torch.Size([4, 3])
    """

    def __init__(
        self,
        cfg: GeneratorConfig | Mapping[str, Any],
        *,
        obs_dim: int,
        num_tasks: int,
        max_timestep: int,
        meta: Mapping[str, Any] | None = None,
    ) -> None:
        super().__init__()
        if isinstance(cfg, Mapping):
            cfg = GeneratorConfig(**cfg)
        if not isinstance(cfg, GeneratorConfig):
            raise TypeError(f"cfg must be a GeneratorConfig or a dict, got {type(cfg).__name__}")
        for name, v in (("obs_dim", obs_dim), ("num_tasks", num_tasks), ("max_timestep", max_timestep)):
            if int(v) != v or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        self.cfg = cfg
        self.obs_dim, self.num_tasks, self.max_timestep = int(obs_dim), int(num_tasks), int(max_timestep)
        self.meta = dict(meta or {})
        self.save_hyperparameters({"cfg": cfg.to_dict(), "obs_dim": self.obs_dim, "num_tasks": self.num_tasks,
                                   "max_timestep": self.max_timestep, "meta": self.meta})
        stats = (self.num_tasks, self.obs_dim) if cfg.normalise == "task" else (self.obs_dim,)
        self.register_buffer("obs_mean", torch.zeros(stats))
        self.register_buffer("obs_std", torch.ones(stats))
        self.register_buffer("norm_fitted", torch.tensor(False))
        self.register_buffer("data_lo", torch.zeros(self.obs_dim))  # raw range trained on so far (x0 clipping)
        self.register_buffer("data_hi", torch.zeros(self.obs_dim))
        self.register_buffer("range_seen", torch.tensor(False))
        self.register_buffer("steps_trained", torch.tensor(0, dtype=torch.long))
        common = {"timestep_conditioned": cfg.timestep_conditioned, "task_conditioned": cfg.task_conditioned}
        if cfg.backbone == "diffusion":
            self.denoiser = TemporalUnet(obs_dim=self.obs_dim, window=cfg.window, num_tasks=self.num_tasks,
                                         dim=cfg.unet_dim, mults=cfg.unet_mults, kernel=cfg.unet_kernel,
                                         groups=cfg.unet_groups, mish=cfg.unet_mish, **common)
            self.ema = copy.deepcopy(self.denoiser).requires_grad_(False)
            self.diffusion = GaussianDiffusion(cfg.diffusion_steps, loss=cfg.loss)
        else:
            flat = cfg.window * self.obs_dim
            self.gen = GANGenerator(out_dim=flat, num_tasks=self.num_tasks, noise_dim=cfg.gan_noise_dim,
                                    hidden=cfg.gan_hidden, time_dim=cfg.gan_time_dim, **common)
            self.critic = Critic(in_dim=flat, num_tasks=self.num_tasks, hidden=cfg.gan_critic_hidden,
                                 time_dim=cfg.gan_time_dim, **common)
            self.automatic_optimization = False
        self.train_logger: Any = None  # set by train_generator
        self.log_prefix = "generator"

    # -- identity ---------------------------------------------------------------------------------------------
    def identity(self) -> dict[str, Any]:
        """What a checkpoint is checked against: the core sizes plus ``meta``."""
        return {"obs_dim": self.obs_dim, "num_tasks": self.num_tasks, "max_timestep": self.max_timestep,
                "window": self.cfg.window, "backbone": self.cfg.backbone, **self.meta}

    def check_compatible(self, meta: Mapping[str, Any]) -> None:
        """Refuse a mismatch between this generator and ``meta`` (e.g. the run's benchmark, tasks, obs_dim).

        Raises:
            ValueError: naming the first mismatching key, with both values.
        """
        mine = self.identity()
        for key, value in meta.items():
            if key not in mine:
                raise ValueError(f"generator checkpoint has no {key!r} (expected {value!r}); it has "
                                 f"{sorted(mine)}")
            if not _same(mine[key], value):
                raise ValueError(f"generator checkpoint is for {key}={mine[key]!r}, this run has {key}={value!r}")

    # -- normalisation ----------------------------------------------------------------------------------------
    def fit_normaliser(self, observations: torch.Tensor, task: torch.Tensor | None = None, *,
                       force: bool = False) -> None:
        """Per-dimension mean/std (std floored at ``cfg.std_floor``) of ``observations`` (``[N, obs_dim]`` or
        ``[N, W, obs_dim]``): a no-op once fitted unless ``force``, and for ``normalise="none"``.

        ``normalise="task"`` fits one mean/std per task from the rows of ``task`` (``[N]``, required then); a
        task with no rows gets the statistics of all rows, so sampling it still lands in the seen range.

        :func:`~lifelong.generative.train_generator` refits it (``force``) at the start of every call, on that
        call's data: in a task stream, a bucket's real states plus the replay of every earlier task. Statistics
        frozen after the first task would put a later task's states far outside the unit range wherever the
        first task barely varies (on CW10, up to 10 standard deviations after hammer), where sampling from
        N(0, I) no longer reaches them.
        """
        if self.cfg.normalise == "none" or (bool(self.norm_fitted) and not force):
            return
        x = observations.reshape(-1, observations.shape[-1]).to(self.obs_mean.device, torch.float32)
        if x.shape[-1] != self.obs_dim:
            raise ValueError(f"observations have {x.shape[-1]} dimensions, the generator {self.obs_dim}")
        floor = self.cfg.std_floor
        mean, std = x.mean(0), x.std(0, unbiased=False).clamp_min(floor)
        if self.cfg.normalise == "task":
            if task is None:
                raise ValueError("normalise='task' fits one mean/std per task: pass the rows' task ids")
            rows = observations.shape[0]
            k = task.reshape(-1).long().to(x.device)
            if k.numel() != rows:
                raise ValueError(f"{k.numel()} task ids for {rows} observations")
            self._check_range("task", k, self.num_tasks)
            k = k.repeat_interleave(x.shape[0] // rows)  # one id per frame of a window
            for i in range(self.num_tasks):
                xi = x[k == i]
                self.obs_mean[i].copy_(xi.mean(0) if len(xi) else mean)
                self.obs_std[i].copy_(xi.std(0, unbiased=False).clamp_min(floor) if len(xi) else std)
        else:
            self.obs_mean.copy_(mean)
            self.obs_std.copy_(std)
        self.norm_fitted.fill_(True)

    def _stats(self, task: torch.Tensor | None, ndim: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and std broadcastable against an ``ndim``-dimensional batch (per row for ``normalise="task"``)."""
        if self.cfg.normalise != "task":
            return self.obs_mean, self.obs_std
        if task is None:
            raise ValueError("normalise='task' needs the rows' task ids")
        k = task.long().to(self.obs_mean.device)
        shape = (k.shape[0],) + (1,) * (ndim - 2) + (self.obs_dim,)
        return self.obs_mean[k].view(shape), self.obs_std[k].view(shape)

    def normalise(self, obs: torch.Tensor, task: torch.Tensor | None = None) -> torch.Tensor:
        """Raw states to the generator's unit scale (``task``: the rows' task ids, needed by ``"task"``)."""
        if self.cfg.normalise == "none":
            return obs
        if not bool(self.norm_fitted):
            raise RuntimeError("the generator's normaliser is not fitted: call fit_normaliser(observations) first "
                               "(train_generator does it on its first data)")
        mean, std = self._stats(task, obs.dim())
        return (obs - mean) / std

    def denormalise(self, x: torch.Tensor, task: torch.Tensor | None = None) -> torch.Tensor:
        """The inverse of :meth:`normalise`."""
        if self.cfg.normalise == "none":
            return x
        mean, std = self._stats(task, x.dim())
        return x * std + mean

    def update_range(self, observations: torch.Tensor) -> None:
        """Widen the per-dimension (raw) range of the data seen so far, used to clip predicted x0."""
        x = observations.to(self.obs_mean.device).float().reshape(-1, self.obs_dim)
        lo, hi = x.min(0).values, x.max(0).values
        if bool(self.range_seen):
            lo, hi = torch.minimum(lo, self.data_lo), torch.maximum(hi, self.data_hi)
        self.data_lo.copy_(lo)
        self.data_hi.copy_(hi)
        self.range_seen.fill_(True)

    def _clip_bounds(self, task: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor] | None:
        if not self.cfg.clip_denoised or not bool(self.range_seen):
            return None
        lo, hi = self.data_lo.view(1, 1, -1), self.data_hi.view(1, 1, -1)
        if self.cfg.normalise == "task":
            rows = 1 if task is None else task.shape[0]
            lo, hi = lo.expand(rows, 1, -1), hi.expand(rows, 1, -1)
        lo, hi = self.normalise(lo, task), self.normalise(hi, task)
        margin = 0.1 * (hi - lo).clamp_min(1e-3)
        return lo - margin, hi + margin

    # -- batches ----------------------------------------------------------------------------------------------
    def check_batch(self, batch: TensorDict) -> TensorDict:
        """Validate a data TensorDict (keys, shapes, timestep and task ranges); returns it with ``"task_id"``."""
        if OBS not in batch:
            raise KeyError(f"generator data need {OBS!r}; got keys {sorted(batch.keys())}")
        obs = batch[OBS]
        want = (self.obs_dim,) if self.cfg.window == 1 else (self.cfg.window, self.obs_dim)
        if tuple(obs.shape[1:]) != want:
            raise ValueError(f"generator observations must be [B, {', '.join(map(str, want))}] (window "
                             f"{self.cfg.window}), got {list(obs.shape)}")
        out = batch
        task = task_column(batch)
        if self.cfg.task_conditioned:
            if task is None:
                if self.num_tasks > 1:
                    raise KeyError(f"generator data need {TASK!r}; got keys {sorted(batch.keys())}")
                task = torch.zeros(batch.shape[0], dtype=torch.long, device=obs.device)
            self._check_range("task", task, self.num_tasks)
            if TASK not in batch:
                out = batch.clone(False)
                out.set(TASK, task.long())
        if self.cfg.timestep_conditioned:
            if TIMESTEP not in batch:
                raise KeyError(f"a timestep-conditioned generator needs 'timestep'; got keys {sorted(batch.keys())}")
            self._check_range("timestep", batch[TIMESTEP], self.max_timestep)
        return out

    @staticmethod
    def _check_range(name: str, v: torch.Tensor, high: int) -> None:
        if v.numel() and (int(v.min()) < 0 or int(v.max()) >= high):
            raise ValueError(f"{name} values must lie in [0, {high}), got [{int(v.min())}, {int(v.max())}]")

    def _cond(self, td: TensorDict) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        t = td[TIMESTEP].long() if self.cfg.timestep_conditioned else None
        k = td[TASK].long() if self.cfg.task_conditioned else None
        return t, k

    def _x0(self, batch: TensorDict) -> torch.Tensor:
        x = self.normalise(batch[OBS].float(), task_column(batch))
        return x.reshape(x.shape[0], self.cfg.window, self.obs_dim)

    # -- loss ------------------------------------------------------------------------------------------------
    def loss(self, batch: TensorDict, *, check: bool = True) -> torch.Tensor:
        """Diffusion: the epsilon-prediction loss (``cfg.loss``) of the trained (non-EMA) denoiser on ``batch``.
        GAN: the critic's WGAN-GP loss ``D(G(z)) - D(x) + gp_weight * GP``. Noise comes from the batch's
        ``"noise"``/``"diffusion_step"`` (``"z"``/``"alpha"``) where present, else from the global RNG.
        ``check=False`` skips :meth:`check_batch` (its range checks read values on the host: on a GPU they wait for
        the device), for batches drawn from data that were checked as a whole, as :func:`train_generator`'s are."""
        if check:
            batch = self.check_batch(batch)
        x0 = self._x0(batch)
        t, k = self._cond(batch)
        if self.cfg.backbone == "diffusion":
            noise = batch.get("noise", None)
            step = batch.get("diffusion_step", None)
            return self.diffusion.loss(lambda x, s: self._train_denoiser(x, s, t, k), x0,
                                       t=None if step is None else step.long(), noise=noise)
        real = x0.flatten(1)
        z = batch.get("z", None)
        z = torch.randn(real.shape[0], self.cfg.gan_noise_dim, device=real.device) if z is None else z
        alpha = batch.get("alpha", None)
        alpha = torch.rand(real.shape[0], 1, device=real.device) if alpha is None else alpha
        fake = self.gen(z, t, k)
        return self._critic_loss(real, fake.detach(), alpha, t, k)

    def _train_denoiser(self, x: torch.Tensor, s: torch.Tensor, t: torch.Tensor | None,
                        k: torch.Tensor | None) -> torch.Tensor:
        """The trained denoiser's forward pass of a loss: through ``torch.compile`` with ``cfg.compile``.

        The compiled module is kept outside the module tree (no second copy of the weights in a state dict). Where it
        cannot be built (no C compiler, an unsupported platform) the first call warns and the U-net runs eagerly,
        which computes the same function.
        """
        if not (self.cfg.compile and torch.is_grad_enabled()):
            return self.denoiser(x, s, t, k)
        net = self.__dict__.get("_training_denoiser")  # the compiled U-net, or the U-net itself after a failure
        if net is not None:
            return net(x, s, t, k)
        net = torch.compile(self.denoiser, dynamic=False)
        try:
            out = net(x, s, t, k)
        except Exception as err:  # noqa: BLE001 - any failure to build the kernels: run eagerly instead
            warnings.warn(f"generator option compile=true: torch.compile could not build the U-net "
                          f"({type(err).__name__}: {str(err).splitlines()[0][:200] if str(err) else ''}); "
                          "training it eagerly", RuntimeWarning, stacklevel=2)
            net = self.denoiser
            out = net(x, s, t, k)
        self.__dict__["_training_denoiser"] = net
        return out

    def _critic_loss(self, real, fake, alpha, t, k) -> torch.Tensor:
        gp = gradient_penalty(self.critic, real, fake, alpha, t, k)
        return self.critic(fake, t, k).mean() - self.critic(real, t, k).mean() + self.cfg.gp_weight * gp

    # -- training (driven by train_generator) -----------------------------------------------------------------
    def training_step(self, batch: TensorDict, batch_idx: int) -> torch.Tensor | None:
        if self.cfg.backbone == "diffusion":
            loss = self.loss(batch, check=False)  # train_generator checked its data as a whole
            self._log_train({"loss": loss})
            return loss
        return self._gan_step(batch)

    def _gan_step(self, batch: TensorDict) -> None:
        cfg = self.cfg
        opt_g, opt_c = self.optimizers()
        x0 = self._x0(batch).flatten(1)
        t, k = self._cond(batch)
        nc = cfg.n_critic
        def split(v):
            return None if v is None else v.reshape(nc, -1, *v.shape[1:])
        xs, ts, ks, zs, alphas = split(x0), split(t), split(k), split(batch["z"]), split(batch["alpha"])
        d_loss = torch.zeros(())
        for i in range(nc):
            ti = None if ts is None else ts[i]
            ki = None if ks is None else ks[i]
            with torch.no_grad():
                fake = self.gen(zs[i], ti, ki)
            d_loss = self._critic_loss(xs[i], fake, alphas[i], ti, ki)
            opt_c.zero_grad(set_to_none=True)
            self.manual_backward(d_loss)
            opt_c.step()
        z_gen = batch["z_gen"].reshape(nc, -1, cfg.gan_noise_dim)[-1]
        ti = None if ts is None else ts[-1]
        ki = None if ks is None else ks[-1]
        g_loss = -self.critic(self.gen(z_gen, ti, ki), ti, ki).mean()
        opt_g.zero_grad(set_to_none=True)
        self.manual_backward(g_loss)
        opt_g.step()
        opt_c.zero_grad(set_to_none=True)  # the generator step left gradients on the critic
        self._log_train({"critic_loss": d_loss, "generator_loss": g_loss})
        self._after_step()

    def optimizer_step(self, *args: Any, **kwargs: Any) -> None:
        # Automatic optimisation (diffusion): count the step and update the EMA right after the optimiser step,
        # before any callback's on_train_batch_end (where train_generator checkpoints).
        super().optimizer_step(*args, **kwargs)
        self._after_step()

    def _after_step(self) -> None:
        self.steps_trained += 1
        cfg = self.cfg
        step = int(self.steps_trained)
        if cfg.backbone == "diffusion" and step % cfg.ema_every == 0:
            with torch.no_grad():
                if step < cfg.ema_start:
                    for e, p in zip(self.ema.parameters(), self.denoiser.parameters()):
                        e.copy_(p)
                else:
                    torch._foreach_lerp_(list(self.ema.parameters()), list(self.denoiser.parameters()),
                                         1.0 - cfg.ema_decay)
                for e, b in zip(self.ema.buffers(), self.denoiser.buffers()):
                    e.copy_(b)

    def _log_train(self, values: Mapping[str, torch.Tensor]) -> None:
        step = int(self.steps_trained) + 1  # the step being taken (counted after the optimiser step)
        if self.train_logger is None or step % self.cfg.log_every:
            return
        logs = {f"{self.log_prefix}/{k}": float(v.detach()) for k, v in values.items()}
        logs[f"{self.log_prefix}/step"] = float(step)
        self.train_logger.log_metrics(logs, step=step)

    def configure_optimizers(self):
        from lifelong.learner import make_adam

        cfg = self.cfg
        if cfg.backbone == "diffusion":
            return make_adam(self.denoiser.parameters(), lr=cfg.lr, betas=cfg.betas, eps=cfg.eps, weight_decay=0.0)
        return [make_adam(self.gen.parameters(), lr=cfg.gan_lr, betas=cfg.gan_betas, eps=cfg.eps, weight_decay=0.0),
                make_adam(self.critic.parameters(), lr=cfg.gan_lr, betas=cfg.gan_betas, eps=cfg.eps,
                          weight_decay=0.0)]

    def transfer_batch_to_device(self, batch: Any, device: torch.device, dataloader_idx: int) -> Any:
        return batch.to(device) if device.type != "cpu" else batch

    # -- sampling ---------------------------------------------------------------------------------------------
    def _conditions(self, n: int | None, condition: TensorDict | None) -> TensorDict:
        if condition is None:
            if n is None:
                raise ValueError("sample() needs n or a condition TensorDict")
            condition = TensorDict({}, batch_size=[int(n)])
        elif n is not None and int(n) != condition.shape[0]:
            raise ValueError(f"n={n} but the condition holds {condition.shape[0]} rows")
        m = condition.shape[0]
        cond = condition.clone(False)
        if self.cfg.timestep_conditioned:
            if TIMESTEP not in cond:
                raise KeyError("a timestep-conditioned generator needs condition['timestep']")
            self._check_range("timestep", cond[TIMESTEP], self.max_timestep)
        if self.cfg.task_conditioned:
            task = task_column(cond)
            if task is None:
                if self.num_tasks > 1:
                    raise KeyError(f"a task-conditioned generator over {self.num_tasks} tasks needs "
                                   f"condition[{TASK!r}]")
                task = torch.zeros(m, dtype=torch.long)
            self._check_range("task", task, self.num_tasks)
            cond.set(TASK, task.long())
        return cond

    @torch.no_grad()
    def sample(
        self,
        n: int | None = None,
        condition: TensorDict | None = None,
        *,
        seed: int | None = None,
        progress: bool = False,
    ) -> TensorDict:
        """Generate states for the given conditions, all of them through one batched denoising loop.

        Args:
            n: how many (required without ``condition``; else must equal its length).
            condition: TensorDict ``[n]`` with ``"timestep"`` and ``"task_id"`` (long), each needed only when the
                generator is conditioned on it.
            seed: makes the samples reproducible (default: drawn from the global torch RNG).
            progress: a progress bar over the chunks.

        Returns:
            TensorDict ``[n]`` on the module's device: ``"observation"`` (raw scale, ``[n, obs_dim]`` or
            ``[n, W, obs_dim]``) plus the condition keys. The rows are processed in chunks of ``cfg.sample_batch``;
            each chunk is one denoising loop (diffusion: ``sample_steps`` DDIM or T ancestral network calls, EMA
            weights; GAN: one call, batch norm in eval mode).
        """
        cond = self._conditions(n, condition)
        m = cond.shape[0]
        dev = self.obs_mean.device
        cfg = self.cfg
        if seed is None:
            seed = int(torch.randint(0, 2**31 - 1, ()).item())
        t_all, k_all = self._cond(cond)
        outs = []
        was_training = self.training
        self.eval()
        chunks = list(range(0, m, cfg.sample_batch))
        for c, start in enumerate(tqdm(chunks, desc="sampling", disable=not progress, leave=False)):
            stop = min(m, start + cfg.sample_batch)
            t = None if t_all is None else t_all[start:stop].to(dev)
            k = None if k_all is None else k_all[start:stop].to(dev)
            gen = torch.Generator(device=dev).manual_seed(derive_seed(seed, "sample", c))
            b = stop - start
            if cfg.backbone == "diffusion":
                x = self.diffusion.sample(lambda x_t, s, t=t, k=k: self.ema(x_t, s, t, k),
                                          (b, cfg.window, self.obs_dim), sampler=cfg.sampler, steps=cfg.sample_steps,
                                          generator=gen, device=dev, clip=self._clip_bounds(k))
            else:
                z = torch.randn(b, cfg.gan_noise_dim, generator=gen, device=dev)
                x = self.gen(z, t, k).reshape(b, cfg.window, self.obs_dim)
            outs.append(self.denormalise(x, k))
        self.train(was_training)
        obs = torch.cat(outs) if outs else torch.zeros(0, cfg.window, self.obs_dim, device=dev)
        if cfg.window == 1:
            obs = obs.reshape(m, self.obs_dim)
        out = cond.to(dev)
        out.set(OBS, obs)
        return out

    # -- generation quality -----------------------------------------------------------------------------------
    @torch.no_grad()
    def replay_quality(self, real: TensorDict, *, seed: int = 0) -> dict[str, float]:
        """How well the generator reproduces held-out real samples (the thesis' generation-quality figure).

        Up to ``cfg.quality_samples`` rows of ``real`` (a seeded subset) are used. Returns:

        * ``diffusion_loss`` (diffusion only): the EMA denoiser's average loss (``cfg.loss``) on them, with noise
          and diffusion steps fixed by ``seed`` (steps stratified evenly over [0, T)), so values are comparable
          across buckets; ``diffusion_loss_l1`` and ``diffusion_loss_l2`` give both variants (the thesis' figure
          plots the L1 one);
        * ``energy_distance`` and ``nn_distance_gen_to_real`` / ``nn_distance_real_to_gen``: between samples
          generated for the same conditions and the real states, in raw units (flattened windows; the
          normaliser is refitted every bucket, raw units stay comparable across buckets);
        * ``num_samples``.
        """
        real = self.check_batch(real)
        g = torch.Generator().manual_seed(derive_seed(seed, "quality"))
        m = real.shape[0]
        if m == 0:
            raise ValueError("replay_quality needs at least one real sample")
        if m > self.cfg.quality_samples:
            real = real[torch.randperm(m, generator=g)[: self.cfg.quality_samples]]
            m = real.shape[0]
        dev = self.obs_mean.device
        real = real.to(dev)
        x0 = self._x0(real)
        t, k = self._cond(real)
        out: dict[str, float] = {"num_samples": float(m)}
        if self.cfg.backbone == "diffusion":
            T = self.cfg.diffusion_steps
            steps = (torch.randperm(m, generator=g) * T // m).to(dev)
            noise = torch.randn(x0.shape, generator=g).to(dev)
            was = self.training
            self.eval()
            for kind in ("l1", "l2"):
                v = self.diffusion.loss(lambda x, s: self.ema(x, s, t, k), x0, t=steps, noise=noise, loss=kind)
                out[f"diffusion_loss_{kind}"] = float(v)
            self.train(was)
            out["diffusion_loss"] = out[f"diffusion_loss_{self.cfg.loss}"]
        cond = real.select(*[key for key in (TIMESTEP, TASK) if key in real])
        fake = self.sample(condition=cond, seed=derive_seed(seed, "quality-sample"))[OBS].float().reshape(m, -1).cpu()
        raw = real[OBS].float().reshape(m, -1).cpu()
        out["energy_distance"] = energy_distance(fake, raw)
        out["nn_distance_gen_to_real"] = nearest_neighbour_distance(fake, raw)
        out["nn_distance_real_to_gen"] = nearest_neighbour_distance(raw, fake)
        return out

    # -- checkpoints ------------------------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write weights and identity to ``path`` atomically (readable by :meth:`load`)."""
        from configs.run import atomic_file

        path = Path(path)
        with atomic_file(path) as f:
            torch.save({"state_dict": self.state_dict(), "hyper_parameters": dict(self.hparams)}, f)
        return path

    @classmethod
    def load(cls, path: str | Path, *, expected_meta: Mapping[str, Any] | None = None,
             map_location: str | torch.device = "cpu") -> Generator:
        """A generator from a checkpoint (:meth:`save` or ``train_generator``'s ``last.ckpt``).

        Args:
            path: the checkpoint.
            expected_meta: identity the run requires (e.g. ``{"benchmark": "cw10", "obs_dim": 39}``); a checkpoint
                from another benchmark, task list or observation size is refused before its weights are read.
            map_location: where the tensors go.

        Raises:
            ValueError: naming the mismatching key.
        """
        ckpt = torch.load(path, map_location=map_location, weights_only=False)
        hp = ckpt.get("hyper_parameters")
        if not hp or "cfg" not in hp:
            raise ValueError(f"{path} is not a generator checkpoint (no generator hyper-parameters)")
        gen = cls(GeneratorConfig(**hp["cfg"]), obs_dim=hp["obs_dim"], num_tasks=hp["num_tasks"],
                  max_timestep=hp["max_timestep"], meta=hp.get("meta"))
        if expected_meta:
            gen.check_compatible(expected_meta)
        gen.load_state_dict(ckpt["state_dict"])
        return gen
