"""WGAN-GP networks (Gulrajani et al. 2017), as in the thesis' GAN ablation (appendix A.2).

* Generator: an MLP of 7 linear layers, batch normalisation and LeakyReLU(0.2) after each but the last; input
  ``[noise ++ task one-hot ++ timestep embedding]``, output the (flattened) window of states. Unlike the reference
  code there is no final tanh: the generator works in the normalised space, which is not bounded to [-1, 1].
* Critic: an MLP of 3 linear layers with LeakyReLU(0.2) after each but the last; input
  ``[states ++ task one-hot ++ timestep embedding]``.
* The timestep j enters both through a sinusoidal encoding and a 2-layer MLP (each network has its own).

The losses (critic: ``D(fake) - D(real) + gp_weight * GP``; generator: ``-D(fake)``) live in
:mod:`lifelong.generative.module`.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from lifelong.generative.unet import SinusoidalEmbedding


def _time_mlp(dim: int) -> nn.Sequential:
    # Sinusoidal encoding -> the thesis' 2-layer MLP.
    return nn.Sequential(SinusoidalEmbedding(dim), nn.Linear(dim, dim * 4), nn.Mish(), nn.Linear(dim * 4, dim))


class _Conditioner(nn.Module):
    def __init__(self, *, num_tasks: int, time_dim: int, timestep_conditioned: bool, task_conditioned: bool) -> None:
        super().__init__()
        self.num_tasks = int(num_tasks)
        self.task_conditioned, self.timestep_conditioned = bool(task_conditioned), bool(timestep_conditioned)
        self.time_mlp = _time_mlp(time_dim) if self.timestep_conditioned else None
        self.dim = (self.num_tasks if self.task_conditioned else 0) + (time_dim if self.timestep_conditioned else 0)

    def forward(self, x: torch.Tensor, timestep: torch.Tensor | None, task: torch.Tensor | None) -> torch.Tensor:
        parts = [x]
        if self.task_conditioned:
            parts.append(F.one_hot(task.long(), self.num_tasks).to(x.dtype))
        if self.timestep_conditioned:
            parts.append(self.time_mlp(timestep))
        return torch.cat(parts, dim=1)


class GANGenerator(nn.Module):
    """``(noise [B, noise_dim], timestep [B], task [B]) -> states [B, out_dim]``; 7 linear layers.

    Examples:
        >>> g = GANGenerator(out_dim=39, num_tasks=3, noise_dim=8, hidden=(16,) * 6, time_dim=8)
        >>> sum(isinstance(m, nn.Linear) for m in g.net), g(torch.randn(4, 8), torch.arange(4), torch.zeros(4)).shape
        (7, torch.Size([4, 39]))
    """

    def __init__(
        self,
        *,
        out_dim: int,
        num_tasks: int,
        noise_dim: int,
        hidden: tuple[int, ...],
        time_dim: int,
        timestep_conditioned: bool = True,
        task_conditioned: bool = True,
    ) -> None:
        super().__init__()
        self.noise_dim = int(noise_dim)
        self.cond = _Conditioner(num_tasks=num_tasks, time_dim=time_dim, timestep_conditioned=timestep_conditioned,
                                 task_conditioned=task_conditioned)
        layers: list[nn.Module] = []
        d = self.noise_dim + self.cond.dim
        for w in hidden:
            layers += [nn.Linear(d, w), nn.BatchNorm1d(w), nn.LeakyReLU(0.2)]
            d = w
        layers.append(nn.Linear(d, out_dim))
        self.net = nn.Sequential(*layers)

    def forward(self, z: torch.Tensor, timestep: torch.Tensor | None, task: torch.Tensor | None) -> torch.Tensor:
        return self.net(self.cond(z, timestep, task))


class Critic(nn.Module):
    """``(states [B, in_dim], timestep [B], task [B]) -> score [B]``; 3 linear layers."""

    def __init__(
        self,
        *,
        in_dim: int,
        num_tasks: int,
        hidden: tuple[int, ...],
        time_dim: int,
        timestep_conditioned: bool = True,
        task_conditioned: bool = True,
    ) -> None:
        super().__init__()
        self.cond = _Conditioner(num_tasks=num_tasks, time_dim=time_dim, timestep_conditioned=timestep_conditioned,
                                 task_conditioned=task_conditioned)
        layers: list[nn.Module] = []
        d = in_dim + self.cond.dim
        for w in hidden:
            layers += [nn.Linear(d, w), nn.LeakyReLU(0.2)]
            d = w
        layers.append(nn.Linear(d, 1))
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor, timestep: torch.Tensor | None, task: torch.Tensor | None) -> torch.Tensor:
        return self.net(self.cond(x, timestep, task)).squeeze(-1)


def gradient_penalty(
    critic: Critic, real: torch.Tensor, fake: torch.Tensor, alpha: torch.Tensor, timestep: torch.Tensor | None,
    task: torch.Tensor | None,
) -> torch.Tensor:
    """``E[(||grad_x D(x_hat)||_2 - 1)^2]`` at ``x_hat = alpha real + (1 - alpha) fake`` (alpha ``[B, 1]``)."""
    x_hat = (alpha * real + (1 - alpha) * fake).requires_grad_(True)
    score = critic(x_hat, timestep, task)
    (grad,) = torch.autograd.grad(score.sum(), x_hat, create_graph=True)
    return ((grad.norm(2, dim=1) - 1) ** 2).mean()
