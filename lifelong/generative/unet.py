"""The denoiser: a 1-D temporal U-net over the window axis (Janner et al.'s ``TemporalUnet``, as in the t-DGR
reference code), conditioned on the diffusion step, the trajectory timestep j and the task one-hot.

Architecture (thesis appendix A.2): ``len(mults)`` (4) down-sampling levels and as many up-sampling levels with
skip connections; every level has two residual blocks (Conv1d -> GroupNorm -> Mish, twice). The diffusion step
enters as a sinusoidal embedding through a 2-layer MLP, added after each block's first convolution. The trajectory
timestep j enters as a sinusoidal embedding through 3 linear layers (a shared 2-layer MLP, then one linear layer per
block) and is added after each block's second convolution, at every level. The task one-hot is appended to the
input channels (the reference code's "conditioning frame") and a learnt linear task embedding is added to the
timestep embedding, so it also reaches every level.

Window 1 (the thesis' single states): the "temporal" axis then has length 1. Convolutions of any kernel over a
zero-padded length-1 axis only ever use their centre tap, so the same U-net is built with kernel size 1, as linear
layers on ``[B, C]`` (a 1x1 convolution on length 1 is a linear layer; the CPU runs ``nn.Linear`` about 3x faster
than ``nn.Conv1d`` here), and the resampling layers become identities: a residual MLP U-net over the state's
channels (widths ``dim * mults``, skip connections, Mish), the same function class at a fraction of the cost.
One change there: GroupNorm over a length-1 axis normalises each group of a few channels on its own, which erases
most of the signal (with 2 channels per group every output is +-1; a first version could not fit a 2-D toy), so
the window-1 layout normalises over all channels at once (one group, i.e. LayerNorm). Longer windows down-sample with
stride-2 convolutions while the length exceeds 1 and up-sample (nearest, then a convolution) back to each skip's exact
length, so any window length works without padding.

Mish (``x * tanh(softplus(x))``) is computed by :class:`Mish` from one exponential on the CPU, where PyTorch's own
kernel (three transcendental functions) was a third of a generator step; the two agree to float32 rounding.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from lifelong.generative.config import MISH_IMPLS


class SinusoidalEmbedding(nn.Module):
    """Transformer sinusoidal position encoding of integer (or real) positions: ``[B] -> [B, dim]``."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        if dim < 2 or dim % 2:
            raise ValueError(f"sinusoidal embedding size must be even and >= 2, got {dim}")
        half = dim // 2
        freqs = torch.exp(torch.arange(half, dtype=torch.float32) * -(math.log(10000.0) / max(half - 1, 1)))
        self.register_buffer("freqs", freqs, persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        arg = x.float()[:, None] * self.freqs[None, :]
        return torch.cat([arg.sin(), arg.cos()], dim=-1)


class _ExpMish(torch.autograd.Function):
    """Mish from one exponential: with ``e = exp(x)``, ``tanh(softplus(x)) = n / (n + 2)`` for ``n = e (e + 2)``.

    ``x`` is clamped at 20 inside the exponential only (there ``n / (n + 2)`` is 1 in float32, as ``tanh`` is), so
    nothing overflows; 16-bit inputs are computed in float32, others in their own dtype. The derivative
    ``tanh(sp) + x sech^2(sp) sigmoid(x)`` is computed in the forward pass from the same ``e`` and kept, so the
    backward pass is one product.
    """

    @staticmethod
    def forward(ctx: Any, x: torch.Tensor) -> torch.Tensor:
        x32 = x.float() if x.element_size() < 4 else x
        e = torch.exp(x32.clamp(max=20.0))
        n = (e + 2.0).mul_(e)
        t = n / n.add(2.0)
        if ctx.needs_input_grad[0]:
            sigmoid = e.div_(e + 1.0)
            ctx.save_for_backward((1.0 - t * t).mul_(sigmoid).mul_(x32).add_(t))
        return t.mul_(x32).to(x.dtype)

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> torch.Tensor:
        (derivative,) = ctx.saved_tensors
        return (grad.to(derivative.dtype) * derivative).to(grad.dtype)


class Mish(nn.Module):
    """``x * tanh(softplus(x))``; ``impl``: ``"exp"`` (:class:`_ExpMish`), ``"torch"`` (``F.mish``) or ``"auto"``
    (``exp`` on CPU tensors of at least :attr:`AUTO_MIN_ELEMENTS` elements, where it measured faster, ``torch``
    elsewhere: a GPU runs ``F.mish`` as one fused kernel, and on small tensors the few element-wise kernels of
    ``exp`` cost more than they save). ``benchmarks/generator_levers.py`` times both."""

    AUTO_MIN_ELEMENTS = 16_384

    def __init__(self, impl: str = "auto") -> None:
        super().__init__()
        if impl not in MISH_IMPLS:
            raise ValueError(f"mish implementation {impl!r}; accepted: {', '.join(MISH_IMPLS)}")
        self.impl = impl

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.impl == "torch" or (self.impl == "auto" and (x.device.type != "cpu"
                                                             or x.numel() < self.AUTO_MIN_ELEMENTS)):
            return F.mish(x)
        return _ExpMish.apply(x)

    def extra_repr(self) -> str:
        return f"impl={self.impl!r}"


def _layer(c_in: int, c_out: int, kernel: int) -> nn.Module:
    # kernel 0 marks the window-1 layout [B, C]: a linear layer (the centre tap of any kernel).
    return nn.Linear(c_in, c_out) if kernel == 0 else nn.Conv1d(c_in, c_out, kernel, padding=kernel // 2)


def _channels(e: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    # Broadcast a per-sample [B, C] embedding over the temporal axis of [B, C, W] (no-op for [B, C]).
    return e if like.dim() == 2 else e[:, :, None]


class ConvBlock(nn.Sequential):
    """Conv1d -> GroupNorm -> Mish (window 1: Linear -> LayerNorm -> Mish)."""

    def __init__(self, c_in: int, c_out: int, kernel: int, groups: int, mish: str = "auto") -> None:
        norm = nn.LayerNorm(c_out) if kernel == 0 else nn.GroupNorm(groups, c_out)
        super().__init__(_layer(c_in, c_out, kernel), norm, Mish(mish))


class ResidualBlock(nn.Module):
    """Two conv blocks; the diffusion-step embedding is added after the first, the condition after the second."""

    def __init__(self, c_in: int, c_out: int, emb_dim: int, kernel: int, groups: int, mish: str = "auto") -> None:
        super().__init__()
        self.block1 = ConvBlock(c_in, c_out, kernel, groups, mish)
        self.block2 = ConvBlock(c_out, c_out, kernel, groups, mish)
        self.diff_proj = nn.Sequential(Mish(mish), nn.Linear(emb_dim, c_out))
        self.cond_proj = nn.Sequential(Mish(mish), nn.Linear(emb_dim, c_out))  # the 3rd linear layer of j's path
        self.skip = _layer(c_in, c_out, kernel if kernel == 0 else 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, diff: torch.Tensor, cond: torch.Tensor | None) -> torch.Tensor:
        h = self.block1(x) + _channels(self.diff_proj(diff), x)
        h = self.block2(h)
        if cond is not None:
            h = h + _channels(self.cond_proj(cond), h)
        return h + self.skip(x)


class Downsample(nn.Module):
    def __init__(self, c: int) -> None:
        super().__init__()
        self.conv = nn.Conv1d(c, c, 3, stride=2, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x) if x.shape[-1] > 1 else x


class Upsample(nn.Module):
    def __init__(self, c: int) -> None:
        super().__init__()
        self.conv = nn.Conv1d(c, c, 3, padding=1)

    def forward(self, x: torch.Tensor, length: int) -> torch.Tensor:
        if x.shape[-1] == length:
            return x
        return self.conv(F.interpolate(x, size=length, mode="nearest"))


class TemporalUnet(nn.Module):
    """Epsilon network ``(x_t [B, W, obs_dim], diffusion step [B], timestep j [B], task [B]) -> [B, W, obs_dim]``.

    Args:
        obs_dim: state size.
        window: frames per sample (1: kernel size 1, no resampling; see the module docstring).
        num_tasks: task one-hot size.
        dim: base width (128 in the reference code).
        mults: channel multiplier per level ((1, 2, 4, 8): 4 levels).
        kernel: temporal kernel size for windows > 1 (5).
        groups: GroupNorm groups.
        timestep_conditioned: use j (t-DGR); False ignores it (DGR).
        task_conditioned: use the task one-hot.
        mish: the Mish implementation (:class:`Mish`): ``"auto"``, ``"exp"`` or ``"torch"``.

    Examples:
        >>> net = TemporalUnet(obs_dim=39, window=1, num_tasks=10, dim=16)
        >>> x, zeros = torch.randn(5, 1, 39), torch.zeros(5, dtype=torch.long)
        >>> net(x, zeros, torch.arange(5), zeros).shape
        torch.Size([5, 1, 39])
    """

    def __init__(
        self,
        *,
        obs_dim: int,
        window: int,
        num_tasks: int,
        dim: int = 128,
        mults: tuple[int, ...] = (1, 2, 4, 8),
        kernel: int = 5,
        groups: int = 8,
        timestep_conditioned: bool = True,
        task_conditioned: bool = True,
        mish: str = "auto",
    ) -> None:
        super().__init__()
        self.obs_dim, self.window, self.num_tasks = int(obs_dim), int(window), int(num_tasks)
        if dim * mults[0] < self.obs_dim:
            # Every path from x_t to the output passes the first level's dim * mults[0] channels a frame, so the
            # network's map from x_t to its noise estimate has at most that rank. At high noise eps is about x_t,
            # and the dimensions it cannot carry keep their noise through sampling: over-dispersed samples (with
            # 32 channels for Meta-World's 39 dimensions, an eps error of 0.29 at diffusion step 950 on a plain
            # Gaussian, where 64 channels reach 0.006).
            warnings.warn(f"denoiser width {dim * mults[0]} (unet_dim {dim} x unet_mults[0] {mults[0]}) is below the "
                          f"state size {self.obs_dim}: its first level is a rank-{dim * mults[0]} bottleneck, so it "
                          f"cannot remove the noise in every state dimension and samples stay over-dispersed; use "
                          f"unet_dim >= {math.ceil(self.obs_dim / mults[0])}", UserWarning, stacklevel=2)
        self.timestep_conditioned, self.task_conditioned = bool(timestep_conditioned), bool(task_conditioned)
        k = 0 if self.window == 1 else int(kernel)  # 0: the window-1 linear layout
        self.diff_mlp = nn.Sequential(SinusoidalEmbedding(dim), nn.Linear(dim, dim * 4), Mish(mish),
                                      nn.Linear(dim * 4, dim))
        self.time_mlp = (nn.Sequential(SinusoidalEmbedding(dim), nn.Linear(dim, dim * 4), Mish(mish),
                                       nn.Linear(dim * 4, dim)) if self.timestep_conditioned else None)
        self.task_emb = nn.Linear(self.num_tasks, dim, bias=False) if self.task_conditioned else None
        c_in = self.obs_dim + (self.num_tasks if self.task_conditioned else 0)
        widths = [dim * m for m in mults]
        self.downs = nn.ModuleList()
        prev = c_in
        for w in widths:
            self.downs.append(nn.ModuleList([ResidualBlock(prev, w, dim, k, groups, mish),
                                             ResidualBlock(w, w, dim, k, groups, mish),
                                             Downsample(w) if self.window > 1 else nn.Identity()]))
            prev = w
        self.mid1 = ResidualBlock(prev, prev, dim, k, groups, mish)
        self.mid2 = ResidualBlock(prev, prev, dim, k, groups, mish)
        self.ups = nn.ModuleList()
        for w in reversed(widths):
            self.ups.append(nn.ModuleList([Upsample(prev) if self.window > 1 else nn.Identity(),
                                           ResidualBlock(prev + w, w, dim, k, groups, mish),
                                           ResidualBlock(w, w, dim, k, groups, mish)]))
            prev = w
        self.final = nn.Sequential(ConvBlock(prev, prev, k, groups, mish),
                                   _layer(prev, self.obs_dim, k if k == 0 else 1))

    def forward(
        self,
        x: torch.Tensor,
        diffusion_step: torch.Tensor,
        timestep: torch.Tensor | None,
        task: torch.Tensor | None,
    ) -> torch.Tensor:
        b = x.shape[0]
        flat = self.window == 1
        h = x.reshape(b, self.obs_dim) if flat else x.transpose(1, 2)  # [B, C] or [B, C, W]
        cond = None
        if self.task_conditioned:
            onehot = F.one_hot(task.long(), self.num_tasks).to(x.dtype)
            h = torch.cat([h, onehot if flat else onehot[:, :, None].expand(b, self.num_tasks, h.shape[-1])], dim=1)
            cond = self.task_emb(onehot)
        if self.timestep_conditioned:
            tj = self.time_mlp(timestep)
            cond = tj if cond is None else cond + tj
        diff = self.diff_mlp(diffusion_step)
        skips: list[torch.Tensor] = []
        for res1, res2, down in self.downs:
            h = res2(res1(h, diff, cond), diff, cond)
            skips.append(h)
            h = down(h)
        h = self.mid2(self.mid1(h, diff, cond), diff, cond)
        for up, res1, res2 in self.ups:
            skip = skips.pop()
            if not flat and h.shape[-1] != skip.shape[-1]:
                h = up(h, skip.shape[-1])
            h = res2(res1(torch.cat([h, skip], dim=1), diff, cond), diff, cond)
        out = self.final(h)
        return out.reshape(b, 1, self.obs_dim) if flat else out.transpose(1, 2)
