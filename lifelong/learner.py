"""The behavioural-cloning learner: an MLP on [observation ++ task one-hot] -> action (thesis appendix A.3).

Normalisation (decided here, see ``TrainConfig``):

* observations are fed raw by default: Meta-World's 39-d proprioceptive observation holds positions in metres,
  quaternions and a gripper opening, all of order 1. Statistics of the first task would misdescribe later tasks
  (dimensions constant in task 1, such as a second object's zero padding, would get a near-zero std) and
  statistics of all tasks would leak the future into a continual learner. ``observation_norm: first_bucket``
  standardises with the first bucket's mean/std, frozen afterwards (std floored at 1e-2); its buffers live in the
  checkpoint.
* actions: the scripted policies' actions are unclipped (often above 1) but the environment clips every action to
  [-1, 1] before applying it. Regressing on the clipped targets learns exactly what the environment executes and
  keeps the MSE from being dominated by meaningless excess; rollouts clip the policy output the same way.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import lightning.pytorch as pl
import torch
import torch.nn.functional as F
from tensordict import TensorDict
from torch import nn

from lifelong.data import ACTION, OBS, TASK

if TYPE_CHECKING:
    from lifelong.strategy import Strategy


def mlp(in_dim: int, out_dim: int, *, hidden: int, layers: int) -> nn.Sequential:
    """``layers`` hidden layers of width ``hidden`` with ReLU, then a linear output."""
    mods: list[nn.Module] = []
    d = in_dim
    for _ in range(layers):
        mods += [nn.Linear(d, hidden), nn.ReLU()]
        d = hidden
    mods.append(nn.Linear(d, out_dim))
    return nn.Sequential(*mods)


def make_adam(params, *, lr: float, betas, eps: float, weight_decay: float) -> torch.optim.Optimizer:
    """Adam, fused where the device supports it (several times faster per step on the CPU), else foreach."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, betas=tuple(betas), eps=eps, weight_decay=weight_decay, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=lr, betas=tuple(betas), eps=eps, weight_decay=weight_decay, foreach=True)


class Learner(pl.LightningModule):
    """MLP behavioural-cloning policy conditioned on a task one-hot.

    Args:
        num_tasks: one-hot dimension (the benchmark's unique tasks).
        obs_dim: observation size (39 on Meta-World).
        action_dim: action size (4).
        hidden: hidden width (512 in the thesis).
        layers: hidden layers (4).
        lr, betas, eps, weight_decay: Adam settings.
        observation_norm: ``"none"`` or ``"first_bucket"``.
        clip_actions: clip targets and rollout actions to [-1, 1].
        log_every_n_steps: how often per-step losses are logged.

    Examples:
        >>> learner = Learner(num_tasks=2, hidden=8, layers=2)
        >>> learner.act(torch.zeros(3, 39), torch.tensor([0, 1, 1])).shape
        torch.Size([3, 4])
    """

    def __init__(
        self,
        *,
        num_tasks: int,
        obs_dim: int = 39,
        action_dim: int = 4,
        hidden: int = 512,
        layers: int = 4,
        lr: float = 1e-4,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
        weight_decay: float = 0.0,
        observation_norm: str = "none",
        clip_actions: bool = True,
        log_every_n_steps: int = 50,
    ) -> None:
        super().__init__()
        self.save_hyperparameters()
        self.num_tasks = int(num_tasks)
        self.net = mlp(obs_dim + num_tasks, action_dim, hidden=hidden, layers=layers)
        self.register_buffer("obs_mean", torch.zeros(obs_dim))
        self.register_buffer("obs_std", torch.ones(obs_dim))
        self.register_buffer("norm_fitted", torch.tensor(False))
        self._strategies: list[Strategy] | None = None

    # -- normalisation ------------------------------------------------------------------------------------------
    def fit_normaliser(self, observations: torch.Tensor) -> None:
        """Freeze observation statistics (``observation_norm="first_bucket"``; a no-op for ``"none"`` or if done)."""
        if self.hparams.observation_norm != "first_bucket" or bool(self.norm_fitted):
            return
        self.obs_mean.copy_(observations.mean(0))
        self.obs_std.copy_(observations.std(0).clamp_min(1e-2))
        self.norm_fitted.fill_(True)

    def inputs(self, obs: torch.Tensor, task_ids: torch.Tensor) -> torch.Tensor:
        """The network input: normalised observation ++ task one-hot."""
        if self.hparams.observation_norm != "none":
            obs = (obs - self.obs_mean) / self.obs_std
        onehot = F.one_hot(task_ids.long(), self.num_tasks).to(obs.dtype)
        return torch.cat([obs, onehot], dim=-1)

    # -- policy ---------------------------------------------------------------------------------------------------
    def forward(self, obs: torch.Tensor, task_ids: torch.Tensor) -> torch.Tensor:
        return self.net(self.inputs(obs, task_ids))

    @torch.no_grad()
    def act(self, obs: torch.Tensor, task_ids: torch.Tensor) -> torch.Tensor:
        """Rollout actions (float32, clipped to [-1, 1] when ``clip_actions``), in eval mode, without gradients."""
        was = self.training
        self.eval()
        dev = self.obs_mean.device
        out = self(torch.as_tensor(obs, dtype=torch.float32, device=dev), torch.as_tensor(task_ids, device=dev))
        self.train(was)
        if self.hparams.clip_actions:
            out = out.clamp(-1.0, 1.0)
        return out.float().cpu()

    def bc_loss(self, batch: TensorDict) -> torch.Tensor:
        """Mean squared error to the (clipped) expert actions (thesis equation 2.1)."""
        target = batch[ACTION]
        if self.hparams.clip_actions:
            target = target.clamp(-1.0, 1.0)
        return F.mse_loss(self(batch[OBS], batch[TASK]), target)

    # -- training -------------------------------------------------------------------------------------------------
    @property
    def strategies(self) -> list["Strategy"]:
        """The trainer's strategy callbacks, in callback order."""
        if self._strategies is None:
            from lifelong.strategy import Strategy  # the contract lives in lifelong/, never in callbacks/

            self._strategies = [cb for cb in self.trainer.callbacks if isinstance(cb, Strategy)]
        return self._strategies

    def training_step(self, batch: TensorDict, batch_idx: int) -> torch.Tensor:
        bc = self.bc_loss(batch)
        total = bc
        terms: dict[str, torch.Tensor] = {}
        for strategy in self.strategies:
            for name, value in strategy.loss_terms(self, batch).items():
                if name in terms or name in ("bc", "total"):
                    raise ValueError(f"loss term {name!r} is defined twice (strategy {strategy.name!r})")
                terms[name] = value
                total = total + value
        if (self.global_step + 1) % self.hparams.log_every_n_steps == 0:  # Lightning's cadence (CSV flushes)
            # Straight to the loggers: LightningModule.log costs about as much as the backward pass of this MLP.
            logs = {"loss/bc": bc, "loss/total": total, **{f"loss/{k}": v for k, v in terms.items()}}
            logs = {k: float(v.detach()) for k, v in logs.items()}
            logs["epoch"] = float(self.current_epoch)
            for logger in self.trainer.loggers:
                logger.log_metrics(logs, step=self.global_step)
        return total

    def configure_optimizers(self) -> torch.optim.Optimizer:
        h = self.hparams
        return make_adam(self.parameters(), lr=h.lr, betas=h.betas, eps=h.eps, weight_decay=h.weight_decay)

    def on_fit_start(self) -> None:
        self._strategies = None

    def transfer_batch_to_device(self, batch: Any, device: torch.device, dataloader_idx: int) -> Any:
        return batch.to(device) if device.type != "cpu" else batch
