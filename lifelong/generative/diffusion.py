"""The Gaussian diffusion process (Ho et al. 2020), independent of the denoising network.

``GaussianDiffusion`` holds the schedule and implements the forward process ``q_sample``, the epsilon-prediction
loss (L2 = thesis eq. 2.6, or L1 = reference code) and two samplers: full ancestral sampling (DDPM, all T steps)
and deterministic DDIM (Song et al. 2021, eta = 0) on a few evenly spaced steps. The network enters as a callable
``eps_fn(x_t, t) -> epsilon`` so schedule, loss and sampler can be swapped independently of it.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

from lifelong.generative.schedule import cosine_beta_schedule

EpsFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def _at(values: torch.Tensor, t: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    # Per-sample schedule value, broadcast over the sample's remaining dimensions.
    return values[t].reshape(t.shape[0], *((1,) * (like.dim() - 1))).to(like.dtype)


class GaussianDiffusion(nn.Module):
    """Cosine-schedule diffusion with epsilon prediction.

    Args:
        timesteps: T (1000 in the thesis).
        loss: ``"l2"`` or ``"l1"``.

    Examples:
        >>> d = GaussianDiffusion(100)
        >>> x0 = torch.randn(8, 3)
        >>> float(d.loss(lambda x, t: torch.zeros_like(x), x0)) > 0
        True
        >>> d.sample(lambda x, t: torch.zeros_like(x), (4, 3), sampler="ddim", steps=10).shape
        torch.Size([4, 3])
    """

    def __init__(self, timesteps: int = 1000, *, loss: str = "l2") -> None:
        super().__init__()
        if loss not in ("l1", "l2"):
            raise ValueError(f"diffusion loss {loss!r}; accepted: l2, l1")
        self.num_timesteps = int(timesteps)
        self.loss_type = loss
        betas = cosine_beta_schedule(self.num_timesteps)
        alphas = 1.0 - betas
        ab = torch.cumprod(alphas, 0)
        ab_prev = torch.cat([torch.ones(1, dtype=ab.dtype), ab[:-1]])
        def reg(name, v):
            return self.register_buffer(name, v.float(), persistent=False)
        reg("betas", betas)
        reg("alphas_cumprod", ab)
        reg("alphas_cumprod_prev", ab_prev)
        reg("sqrt_ab", ab.sqrt())
        reg("sqrt_1m_ab", (1 - ab).sqrt())
        reg("sqrt_recip_ab", (1 / ab).sqrt())
        reg("sqrt_recipm1_ab", (1 / ab - 1).sqrt())
        post_var = betas * (1 - ab_prev) / (1 - ab)
        reg("posterior_log_var", post_var.clamp(min=1e-20).log())
        reg("posterior_c0", betas * ab_prev.sqrt() / (1 - ab))
        reg("posterior_ct", (1 - ab_prev) * alphas.sqrt() / (1 - ab))

    # -- forward process and loss --------------------------------------------------------------------------------
    def q_sample(self, x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """``x_t = sqrt(alpha_bar_t) x0 + sqrt(1 - alpha_bar_t) noise``."""
        return _at(self.sqrt_ab, t, x0) * x0 + _at(self.sqrt_1m_ab, t, x0) * noise

    def loss(
        self,
        eps_fn: EpsFn,
        x0: torch.Tensor,
        *,
        t: torch.Tensor | None = None,
        noise: torch.Tensor | None = None,
        reduction: str = "mean",
        loss: str | None = None,
    ) -> torch.Tensor:
        """The epsilon-prediction loss ``E ||eps - eps_theta(x_t, t)||`` (L2 or L1).

        Args:
            eps_fn: the network, ``eps_fn(x_t, t)``.
            x0: clean samples ``[B, ...]``.
            t: diffusion steps ``[B]`` in ``[0, T)`` (default: uniform from the global RNG).
            noise: the noise (default: standard normal from the global RNG).
            reduction: ``"mean"`` (a scalar) or ``"none"`` (the per-sample mean, ``[B]``).
            loss: override the configured ``"l1"``/``"l2"``.
        """
        if t is None:
            t = torch.randint(0, self.num_timesteps, (x0.shape[0],), device=x0.device)
        if noise is None:
            noise = torch.randn_like(x0)
        pred = eps_fn(self.q_sample(x0, t, noise), t)
        kind = loss or self.loss_type
        err = (pred - noise).abs() if kind == "l1" else (pred - noise) ** 2
        if reduction == "none":
            return err.reshape(err.shape[0], -1).mean(1)
        return err.mean()

    def predict_x0(self, x_t: torch.Tensor, t: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        """``x0 = (x_t - sqrt(1 - alpha_bar_t) eps) / sqrt(alpha_bar_t)``."""
        return _at(self.sqrt_recip_ab, t, x_t) * x_t - _at(self.sqrt_recipm1_ab, t, x_t) * eps

    # -- samplers -----------------------------------------------------------------------------------------------
    def ddim_timesteps(self, steps: int) -> list[int]:
        """``steps`` evenly spaced diffusion steps from T-1 down to 0 (both ends included)."""
        steps = max(1, min(int(steps), self.num_timesteps))
        if steps == 1:
            return [self.num_timesteps - 1]
        ts = torch.linspace(self.num_timesteps - 1, 0, steps).round().long().tolist()
        return list(dict.fromkeys(ts))  # unique, order kept

    @torch.no_grad()
    def sample(
        self,
        eps_fn: EpsFn,
        shape: tuple[int, ...],
        *,
        sampler: str = "ancestral",
        steps: int | None = None,
        generator: torch.Generator | None = None,
        device: torch.device | str | None = None,
        clip: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """Denoise pure noise of ``shape`` into samples: one loop over the diffusion steps for the whole batch.

        Args:
            eps_fn: the network.
            shape: ``[B, ...]``.
            sampler: ``"ancestral"`` (all T steps) or ``"ddim"`` (``steps`` steps, deterministic given x_T).
            steps: DDIM steps.
            generator: the source of all noise (x_T and the ancestral noise), for reproducible samples.
            device: where to sample (default: the schedule's device).
            clip: ``(lo, hi)`` broadcastable bounds for every predicted x0, or None.
        """
        device = torch.device(device) if device is not None else self.betas.device
        x = torch.randn(shape, generator=generator, device=device)
        b = shape[0]

        def x0_of(x_t: torch.Tensor, t_b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            eps = eps_fn(x_t, t_b)
            x0 = self.predict_x0(x_t, t_b, eps)
            if clip is not None:
                x0 = torch.maximum(torch.minimum(x0, clip[1]), clip[0])
                eps = (_at(self.sqrt_recip_ab, t_b, x_t) * x_t - x0) / _at(self.sqrt_recipm1_ab, t_b, x_t)
            return x0, eps

        if sampler == "ancestral":
            for i in reversed(range(self.num_timesteps)):
                t_b = torch.full((b,), i, device=device, dtype=torch.long)
                x0, _ = x0_of(x, t_b)
                mean = _at(self.posterior_c0, t_b, x) * x0 + _at(self.posterior_ct, t_b, x) * x
                if i > 0:
                    noise = torch.randn(x.shape, generator=generator, device=device)
                    x = mean + (0.5 * _at(self.posterior_log_var, t_b, x)).exp() * noise
                else:
                    x = mean
            return x
        if sampler == "ddim":
            ts = self.ddim_timesteps(steps if steps is not None else self.num_timesteps)
            for k, i in enumerate(ts):
                t_b = torch.full((b,), i, device=device, dtype=torch.long)
                x0, eps = x0_of(x, t_b)
                if k + 1 == len(ts):
                    x = x0
                    break
                ab_prev = self.alphas_cumprod[ts[k + 1]].to(x.dtype)
                x = ab_prev.sqrt() * x0 + (1 - ab_prev).sqrt() * eps
            return x
        raise ValueError(f"sampler {sampler!r}; accepted: ancestral, ddim")

