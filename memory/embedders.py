"""Token embedders of the memory Transformer (thesis appendix, "Neural Network Architectures").

Each observation embedder maps a flat batch of observations ``[N, ...]`` to ``[N, d_model]``; the Transformer calls
it on the real (unpadded) steps only. The layer names (``cnn``, ``fc``, ``mlp``) follow the thesis' listings.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["MinigridEmbedder", "NatureCNN", "ActionEmbedder"]

# Minigrid's 7x7x3 encoding is (object index, colour index, state) per cell.
MINIGRID_OBJECTS, MINIGRID_COLOURS, MINIGRID_STATES = 11, 6, 3


class MinigridEmbedder(nn.Module):
    """Minigrid partial view -> ``d_model`` (the LTMB embedder).

    The 7x7x3 encoding is one-hot encoded to 20 channels (11 objects, 6 colours, 3 states), then
    ``Conv3x3(20->40, pad 1) ReLU Conv3x3(40->80, pad 1) ReLU``, flattened (3,920) and ``Linear(3920 -> d_model) Tanh``.

    Args:
        d_model: output width.

    Examples:
        >>> emb = MinigridEmbedder(d_model=32)
        >>> emb(torch.zeros(5, 7, 7, 3, dtype=torch.uint8)).shape
        torch.Size([5, 32])
    """

    def __init__(self, d_model: int = 512) -> None:
        super().__init__()
        channels = MINIGRID_OBJECTS + MINIGRID_COLOURS + MINIGRID_STATES
        self.cnn = nn.Sequential(
            nn.Conv2d(channels, 40, kernel_size=3, padding=1),
            nn.ReLU(),
            nn.Conv2d(40, 80, kernel_size=3, padding=1),
            nn.ReLU(),
        )
        self.fc = nn.Sequential(nn.Linear(80 * 7 * 7, d_model), nn.Tanh())

    @staticmethod
    def one_hot(obs: Tensor) -> Tensor:
        """``[N, 7, 7, 3]`` integer encoding -> ``[N, 20, 7, 7]`` float one-hot (objects, colours, states)."""
        obs = obs.long()
        planes = torch.cat(
            [
                F.one_hot(obs[..., 0], MINIGRID_OBJECTS),
                F.one_hot(obs[..., 1], MINIGRID_COLOURS),
                F.one_hot(obs[..., 2], MINIGRID_STATES),
            ],
            dim=-1,
        )
        return planes.permute(0, 3, 1, 2).float()

    def forward(self, obs: Tensor) -> Tensor:
        """Args: obs ``[N, 7, 7, 3]`` integer Minigrid encoding. Returns ``[N, d_model]``."""
        if obs.shape[-3:] != (7, 7, 3):
            raise ValueError(f"MinigridEmbedder expects [N, 7, 7, 3] observations, got {tuple(obs.shape)}")
        return self.fc(self.cnn(self.one_hot(obs)).flatten(1))


class NatureCNN(nn.Module):
    """Square RGB frame (84x84 for Memory Gym) -> ``d_model`` (Mnih et al. 2015, "Human-level control").

    ``Conv8x8/4(3->32) ReLU Conv4x4/2(32->64) ReLU Conv3x3/1(64->64) ReLU``, flattened (3,136 at 84x84: 64 x 7 x 7)
    and ``Linear(-> d_model) Tanh``. Input is ``uint8`` HWC as the environments return it; pixels are scaled to
    ``[0, 1]``. ``frame_size`` 42 (``envs.memorygym``'s halved frames) leaves the layers as they are and the
    convolutions end on one cell (64 features).

    Args:
        d_model: output width.
        frame_size: the frames' height and width (at least 36, the convolutions' reach).
        memory_format: the convolutions' layout, the same numbers up to float rounding: ``"input"`` takes the
            frames as they come (HWC frames permuted to NCHW are channels-last in memory) with NCHW weights,
            ``"contiguous"`` copies the frames to NCHW first, ``"channels_last"`` keeps frames and weights
            channels-last; ``"auto"`` (default) is ``"contiguous"`` for frames of 64 pixels or more (1.20x at 84x84
            in float32 on one core) and ``"input"`` below (the same speed at 42x42), as measured by
            ``benchmarks/cnn_speed.py`` (docs/results/speed.md).

    Examples:
        >>> NatureCNN(d_model=16)(torch.zeros(2, 84, 84, 3, dtype=torch.uint8)).shape
        torch.Size([2, 16])
    """

    def __init__(self, d_model: int = 512, frame_size: int = 84,
                 memory_format: Literal["auto", "input", "contiguous", "channels_last"] = "auto") -> None:
        super().__init__()
        if memory_format not in ("auto", "input", "contiguous", "channels_last"):
            raise ValueError(f"memory_format must be 'auto', 'input', 'contiguous' or 'channels_last', "
                             f"got {memory_format!r}")
        if memory_format == "auto":
            memory_format = "contiguous" if frame_size >= 64 else "input"
        self.frame_size = int(frame_size)
        self.memory_format = memory_format
        self.cnn = nn.Sequential(
            nn.Conv2d(3, 32, kernel_size=8, stride=4),
            nn.ReLU(),
            nn.Conv2d(32, 64, kernel_size=4, stride=2),
            nn.ReLU(),
            nn.Conv2d(64, 64, kernel_size=3, stride=1),
            nn.ReLU(),
        )
        try:  # the flattened width, from the layers themselves (3,136 at 84x84)
            with torch.no_grad():
                features = self.cnn(torch.zeros(1, 3, self.frame_size, self.frame_size)).numel()
        except RuntimeError as err:  # a frame smaller than the convolutions' reach
            raise ValueError(f"NatureCNN needs frames of at least 36x36 pixels, got frame_size={frame_size!r}") from err
        self.fc = nn.Sequential(nn.Linear(features, d_model), nn.Tanh())
        if memory_format == "channels_last":
            self.cnn.to(memory_format=torch.channels_last)

    def forward(self, obs: Tensor) -> Tensor:
        """Args: obs ``[N, S, S, 3]``, S = ``frame_size`` (uint8 0..255, or float in [0, 1]).

        Returns ``[N, d_model]``."""
        s = self.frame_size
        if obs.shape[-3:] != (s, s, 3):
            raise ValueError(f"NatureCNN expects [N, {s}, {s}, 3] HWC frames, got {tuple(obs.shape)}")
        x = obs.permute(0, 3, 1, 2)
        if self.memory_format == "contiguous":
            x = x.contiguous()
        elif self.memory_format == "channels_last":
            x = x.contiguous(memory_format=torch.channels_last)
        # uint8 -> float is a new tensor, scaled in place (the same numbers as `/ 255.0`, one allocation fewer)
        x = x.float().div_(255.0) if x.dtype == torch.uint8 else x.float()
        return self.fc(self.cnn(x).flatten(1))


class ActionEmbedder(nn.Module):
    """Discrete action -> ``d_model``: one-hot through ``Linear(num_actions -> d_model) Tanh``.

    The one-hot product is computed as a row lookup of the weight (the same numbers, without building the one-hot).

    Args:
        num_actions: size of the discrete action set.
        d_model: output width.
    """

    def __init__(self, num_actions: int, d_model: int = 512) -> None:
        super().__init__()
        self.num_actions = num_actions
        self.mlp = nn.Sequential(nn.Linear(num_actions, d_model), nn.Tanh())

    def forward(self, actions: Tensor) -> Tensor:
        """Args: actions int64 of any shape ``S``. Returns ``[*S, d_model]``."""
        linear = self.mlp[0]
        return torch.tanh(F.embedding(actions, linear.weight.t()) + linear.bias)
