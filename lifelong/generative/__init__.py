"""Generative replay's generators (thesis ch. 2): a conditional diffusion model over states (1-D temporal U-net,
cosine schedule, epsilon prediction, EMA, ancestral or DDIM sampling) or a WGAN-GP, behind one small face.

    >>> from lifelong.generative import GeneratorConfig, Generator, train_generator, make_windows  # doctest: +SKIP

``GeneratorConfig`` (sizes and settings, thesis defaults), ``Generator`` (the LightningModule: ``loss``,
``sample``, ``replay_quality``, checkpoints with identity checks), ``train_generator`` (a resumable fixed number of
steps with its own Trainer, safe inside another Trainer's callback), ``make_windows`` (demonstrations to training
samples), ``DynamicsModel`` (CRIL's (s, a) -> s' model).
"""

from lifelong.generative.config import GeneratorConfig
from lifelong.generative.diffusion import GaussianDiffusion
from lifelong.generative.dynamics import DynamicsModel, transitions
from lifelong.generative.module import Generator
from lifelong.generative.schedule import cosine_alpha_bar, cosine_beta_schedule
from lifelong.generative.train import train_generator
from lifelong.generative.windows import make_windows

__all__ = [
    "DynamicsModel",
    "GaussianDiffusion",
    "Generator",
    "GeneratorConfig",
    "cosine_alpha_bar",
    "cosine_beta_schedule",
    "make_windows",
    "train_generator",
    "transitions",
]
