"""``GeneratorConfig``: every knob of a generative-replay generator, with the thesis' values as defaults.

Defaults are the ``paper`` settings (thesis ch. 2 and appendix A.1/A.2; where the thesis is silent, its reference
code github.com/WilliamYue37/t-DGR): 1000 diffusion steps, cosine schedule, 10^4 generator steps per task plus
5 x 10^4 warm-up steps on the first task, batch 32 and Adam lr 1e-4 (the appendix tables), an EMA copy with decay
0.995 updated every 10 steps from step 2000 (reference code), full ancestral sampling. Presets override sizes
through the strategy options (``GeneratorConfig(**options)``); unknown keys and bad values raise
:class:`configs.errors.ConfigError` naming the key and what is accepted.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

from configs.errors import ConfigError

BACKBONES = ("diffusion", "gan")
LOSSES = ("l2", "l1")
SAMPLERS = ("ancestral", "ddim")
NORMALISERS = ("standard", "task", "none")
MISH_IMPLS = ("auto", "exp", "torch")


@dataclass
class GeneratorConfig:
    """Generator settings (see the module docstring for where each default comes from).

    Args:
        backbone: ``"diffusion"`` (thesis) or ``"gan"`` (WGAN-GP ablation).
        window: frames per sample: 1 = the thesis (single states s_j conditioned on j), 16 = the reference code
            (16 consecutive frames conditioned on the window's first timestep).
        timestep_conditioned: condition on the trajectory timestep j (t-DGR); False gives DGR's i.i.d. states.
        task_conditioned: condition on the task one-hot (all three strategies replay chosen past tasks).
        loss: epsilon-prediction loss, ``"l2"`` (thesis eq. 2.6) or ``"l1"`` (reference code). Diffusion only.
        diffusion_steps: T of the diffusion process.
        sampler: ``"ancestral"`` (all T steps, DDPM) or ``"ddim"`` (deterministic, ``sample_steps`` steps).
        sample_steps: denoising steps of the DDIM sampler (ignored by the ancestral one).
        clip_denoised: clip every predicted x0 to the per-dimension range of the data trained on so far (widened
            by 10% of its span), as the reference code clipped to [-1, 1], its data's range.
        steps_per_task: generator optimisation steps per bucket.
        warmup_steps: extra steps on the first bucket.
        batch_size: samples per step (per critic step for the GAN).
        lr, betas, eps: Adam (diffusion: the appendix' 1e-4, (0.9, 0.999); the GAN has its own below).
        ema_decay, ema_every, ema_start: EMA of the denoiser (decay, update period in steps, first step; before
            ``ema_start`` the EMA copies the weights).
        sample_batch: samples per chunk of the batched sampler.
        normalise: ``"standard"``: per-dimension mean/std from :meth:`Generator.fit_normaliser`, std floored at
            ``std_floor``, refitted at every bucket on what the generator trains on (real plus replay);
            ``"task"``: the same, one mean/std per task (needs ``task_conditioned``: sampling a task
            denormalises with its own statistics), so each task's states fill the unit range whatever the spread
            between tasks; ``"none"``: raw states (the reference code).
        std_floor: the smallest std used by the normaliser (raw units).
        unet_dim, unet_mults, unet_kernel, unet_groups: U-net base width, channel multipliers per level (4 levels
            in the thesis), temporal kernel size and GroupNorm groups.
        unet_mish: how the U-net computes Mish (the same function to float32 rounding): ``"auto"`` (``"exp"`` for
            CPU tensors of 16,384 elements or more, ``"torch"`` otherwise), ``"exp"`` (one exponential, the
            derivative kept from the forward pass; 1.3x a ``small`` generator training step and 1.45x its sampler
            on the CPU, ``benchmarks/generator_levers.py``) or ``"torch"`` (``F.mish``).
        compile: train the diffusion U-net through ``torch.compile`` (sampling stays eager). On the CPU 1.37x a
            ``small`` training step over eager ``unet_mish: exp`` (1.63x over ``F.mish``), after about 80 s of
            compiling once per process (``benchmarks/generator_levers.py --compile``); it needs a C compiler and
            falls back to eager training, with a warning, where the kernels cannot be built.
        gan_noise_dim: latent size of the GAN generator.
        gan_hidden: the 6 hidden widths of the GAN generator (7 linear layers, thesis appendix A.2).
        gan_critic_hidden: the 2 hidden widths of the critic (3 linear layers).
        gan_time_dim: size of the sinusoidal timestep encoding fed to the GANs' 2-layer MLPs.
        gan_lr, gan_betas: Adam for both GAN networks (WGAN-GP paper: 1e-4, (0, 0.9), as the reference code).
        gp_weight: gradient-penalty weight (10).
        n_critic: critic steps per generator step (5). One ``train_generator`` step of the GAN is ``n_critic``
            critic updates on fresh batches followed by one generator update.
        log_every: steps between logged losses.
        quality_samples: at most this many held-out samples in :meth:`Generator.replay_quality`.

    Examples:
        >>> GeneratorConfig(backbone="gan", window=1).n_critic
        5
        >>> GeneratorConfig(**{"bogus": 1})  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        configs.errors.ConfigError: unknown generator option 'bogus'; accepted: backbone, window, ...
    """

    backbone: Literal["diffusion", "gan"] = "diffusion"
    window: int = 1
    timestep_conditioned: bool = True
    task_conditioned: bool = True
    loss: Literal["l2", "l1"] = "l2"
    diffusion_steps: int = 1000
    sampler: Literal["ancestral", "ddim"] = "ancestral"
    sample_steps: int = 1000
    clip_denoised: bool = True
    steps_per_task: int = 10_000
    warmup_steps: int = 50_000
    batch_size: int = 32
    lr: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    eps: float = 1e-8
    ema_decay: float = 0.995
    ema_every: int = 10
    ema_start: int = 2000
    sample_batch: int = 4096
    normalise: Literal["standard", "task", "none"] = "standard"
    std_floor: float = 0.1
    unet_dim: int = 128
    unet_mults: tuple[int, ...] = (1, 2, 4, 8)
    unet_kernel: int = 5
    unet_groups: int = 8
    unet_mish: Literal["auto", "exp", "torch"] = "auto"
    compile: bool = False
    gan_noise_dim: int = 64
    gan_hidden: tuple[int, ...] = (256, 512, 1024, 1024, 1024, 1024)
    gan_critic_hidden: tuple[int, ...] = (512, 256)
    gan_time_dim: int = 64
    gan_lr: float = 1e-4
    gan_betas: tuple[float, float] = (0.0, 0.9)
    gp_weight: float = 10.0
    n_critic: int = 5
    log_every: int = 50
    quality_samples: int = 2048

    def __post_init__(self) -> None:
        def choice(key: str, accepted: tuple[str, ...]) -> None:
            if getattr(self, key) not in accepted:
                raise ConfigError(f"generator option {key}={getattr(self, key)!r}; accepted: {', '.join(accepted)}")

        choice("backbone", BACKBONES)
        choice("loss", LOSSES)
        choice("sampler", SAMPLERS)
        choice("normalise", NORMALISERS)
        choice("unet_mish", MISH_IMPLS)
        for key in ("compile", "clip_denoised", "timestep_conditioned", "task_conditioned"):
            if not isinstance(getattr(self, key), bool):
                raise ConfigError(f"generator option {key}={getattr(self, key)!r} must be true or false")
        if self.normalise == "task" and not self.task_conditioned:
            raise ConfigError("generator option normalise='task' needs task_conditioned: true (sampling a task "
                              "denormalises with that task's statistics)")
        for key in ("betas", "gan_betas", "unet_mults", "gan_hidden", "gan_critic_hidden"):
            value = getattr(self, key)
            if not isinstance(value, (list, tuple)):
                raise ConfigError(f"generator option {key}={value!r} must be a list")
            setattr(self, key, tuple(value))
        positive = ("window", "diffusion_steps", "sample_steps", "batch_size", "ema_every", "sample_batch",
                    "unet_dim", "unet_kernel", "unet_groups", "gan_noise_dim", "gan_time_dim", "n_critic",
                    "log_every", "quality_samples")
        for key in positive:
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"generator option {key}={value!r} must be a positive integer")
        for key in ("steps_per_task", "warmup_steps", "ema_start"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ConfigError(f"generator option {key}={value!r} must be a non-negative integer")
        for key in ("lr", "gan_lr", "std_floor", "eps"):
            value = getattr(self, key)
            if isinstance(value, str):
                try:
                    value = float(value)  # YAML 1.1 reads 3e-4 as a string
                except ValueError:
                    raise ConfigError(f"generator option {key}={value!r} must be a positive number") from None
                setattr(self, key, value)
            if not isinstance(value, (int, float)) or value <= 0:
                raise ConfigError(f"generator option {key}={value!r} must be a positive number")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ConfigError(f"generator option ema_decay={self.ema_decay!r} must be in [0, 1)")
        if self.gp_weight < 0:
            raise ConfigError(f"generator option gp_weight={self.gp_weight!r} must be >= 0")
        if self.sampler == "ddim" and self.sample_steps > self.diffusion_steps:
            raise ConfigError(f"generator option sample_steps={self.sample_steps} exceeds diffusion_steps="
                              f"{self.diffusion_steps}")
        if self.unet_dim % self.unet_groups:
            raise ConfigError(f"generator option unet_dim={self.unet_dim} must be a multiple of unet_groups="
                              f"{self.unet_groups}")
        if self.unet_kernel % 2 == 0:
            raise ConfigError(f"generator option unet_kernel={self.unet_kernel} must be odd")
        if not self.unet_mults or any(not isinstance(m, int) or m < 1 for m in self.unet_mults):
            raise ConfigError(f"generator option unet_mults={self.unet_mults!r} must be positive integers")
        if len(self.gan_hidden) != 6:
            raise ConfigError(f"generator option gan_hidden={self.gan_hidden!r} must list 6 widths (the thesis' "
                              "7 linear layers)")
        if len(self.gan_critic_hidden) != 2:
            raise ConfigError(f"generator option gan_critic_hidden={self.gan_critic_hidden!r} must list 2 widths "
                              "(the thesis' 3 linear layers)")

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (lists for tuples), the inverse of ``GeneratorConfig(**d)``."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def keys(cls) -> list[str]:
        """The accepted option names."""
        return [f.name for f in dataclasses.fields(cls)]


_dataclass_init = GeneratorConfig.__init__


def _checked_init(self: GeneratorConfig, *args: Any, **kwargs: Any) -> None:
    accepted = GeneratorConfig.keys()
    for key in kwargs:
        if key not in accepted:
            raise ConfigError(f"unknown generator option {key!r}; accepted: {', '.join(accepted)}")
    _dataclass_init(self, *args, **kwargs)


_checked_init.__doc__ = _dataclass_init.__doc__
GeneratorConfig.__init__ = _checked_init  # type: ignore[method-assign]
