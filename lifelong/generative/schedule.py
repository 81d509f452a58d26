"""The cosine noise schedule of Nichol & Dhariwal (2021), "Improved denoising diffusion probabilistic models", eq. 17.

``alpha_bar(t) = f(t) / f(0)`` with ``f(t) = cos^2(((t / T) + s) / (1 + s) * pi / 2)`` and ``s = 0.008``;
``beta_t = 1 - alpha_bar(t) / alpha_bar(t - 1)``, clipped at 0.999 (the paper's clip: without it beta_T = 1
at t = T, where f vanishes).
"""

from __future__ import annotations

import math

import torch


def cosine_alpha_bar(t: torch.Tensor | float, timesteps: int, s: float = 0.008) -> torch.Tensor:
    """The closed form ``alpha_bar(t) = cos^2(((t/T)+s)/(1+s) * pi/2) / cos^2(s/(1+s) * pi/2)`` (float64).

    Args:
        t: continuous or integer diffusion time(s) in ``[0, T]``.
        timesteps: ``T``.
        s: the offset that keeps ``beta`` from vanishing near ``t = 0``.
    """
    t = torch.as_tensor(t, dtype=torch.float64)
    f = torch.cos(((t / timesteps) + s) / (1 + s) * math.pi / 2) ** 2
    f0 = math.cos(s / (1 + s) * math.pi / 2) ** 2
    return f / f0


def cosine_beta_schedule(timesteps: int, s: float = 0.008, max_beta: float = 0.999) -> torch.Tensor:
    """``beta_1..beta_T`` (float64, shape ``[T]``) of the cosine schedule, clipped at ``max_beta``.

    Examples:
        >>> b = cosine_beta_schedule(1000)
        >>> b.shape, bool((b > 0).all()), float(b.max())
        (torch.Size([1000]), True, 0.999)
    """
    if timesteps < 1:
        raise ValueError(f"diffusion timesteps must be >= 1, got {timesteps}")
    ab = cosine_alpha_bar(torch.arange(timesteps + 1, dtype=torch.float64), timesteps, s)
    return (1 - ab[1:] / ab[:-1]).clamp(max=max_beta)
