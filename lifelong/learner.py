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
from lightning.pytorch.callbacks import ModelCheckpoint, ProgressBar
from lightning.pytorch.plugins.precision import MixedPrecision, Precision
from lightning.pytorch.utilities.model_helpers import is_overridden
from tensordict import TensorDict
from torch import nn

from configs.keys import ACTION, OBS, TASK

if TYPE_CHECKING:
    from lifelong.strategy import Strategy


# Lightning hooks that run around every optimizer step (see Learner.steps_per_loader_batch).
_STEP_HOOKS = ("on_train_batch_start", "on_train_batch_end", "on_before_backward", "on_after_backward",
               "on_before_optimizer_step", "on_before_zero_grad")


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
        steps_per_batch: optimizer steps per Lightning batch where nothing needs Lightning's per-step hooks (see
            :meth:`steps_per_loader_batch`); the same steps on the same batches as one step per batch, without
            Lightning's per-step cost (at batch 32 a 4 x 512 MLP step is a few milliseconds on a core and
            microseconds on a GPU; Lightning's loop around it about a millisecond).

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
        steps_per_batch: int = 32,
    ) -> None:
        super().__init__()
        self.save_hyperparameters()
        # By hand: Lightning's automatic loop (closure, hooks) costs more per step than this MLP at batch 32.
        self.automatic_optimization = False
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
    def strategies(self) -> list[Strategy]:
        """The trainer's strategy callbacks, in callback order."""
        if self._strategies is None:
            from lifelong.strategy import (
                Strategy,  # the contract lives in lifelong/, never in callbacks/
            )

            self._strategies = [cb for cb in self.trainer.callbacks if isinstance(cb, Strategy)]
        return self._strategies

    def steps_per_loader_batch(self, trainer: pl.Trainer) -> int:
        """Optimizer steps per Lightning batch: ``steps_per_batch`` where every per-step hook in the run is one
        this module can take for granted, else 1 (every step then goes through Lightning's hooks as usual).

        Several steps per batch need one process (DDP synchronises gradients in Lightning's backward), no gradient
        scaler or clipping, and no callback that acts on every step (``on_train_batch_*``, ``on_before_backward``,
        ``on_after_backward``, ``on_before_optimizer_step``, ``on_before_zero_grad``: PackNet's gradient masks),
        except progress bars, a :class:`ModelCheckpoint` that saves by epoch and callbacks that set
        ``accepts_step_chunks = True`` (their batch hooks then see one batch per chunk of steps).
        """
        k = int(self.hparams.steps_per_batch)
        if k <= 1 or trainer.world_size > 1 or trainer.gradient_clip_val:
            return 1
        plugin = trainer.precision_plugin
        if not (type(plugin) is Precision or (isinstance(plugin, MixedPrecision) and plugin.scaler is None)):
            return 1
        for cb in trainer.callbacks:
            if isinstance(cb, ProgressBar) or getattr(cb, "accepts_step_chunks", False):
                continue
            if isinstance(cb, ModelCheckpoint) and not (cb._every_n_train_steps or cb._train_time_interval):
                continue
            if any(is_overridden(hook, cb, pl.Callback) for hook in _STEP_HOOKS):
                return 1
        if any(is_overridden(hook, self, pl.LightningModule) for hook in _STEP_HOOKS):
            return 1
        return k

    def step_loss(self, batch: TensorDict) -> torch.Tensor:
        """The BC loss plus every strategy's terms for one batch; logged (a host sync) only at the cadence."""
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

    def training_step(self, batch: TensorDict | list[TensorDict], batch_idx: int) -> torch.Tensor:
        """One optimizer step per batch; a list of batches (see :meth:`steps_per_loader_batch`) takes one step per
        batch in a plain PyTorch loop, and returns the sum of their losses (non-finite if any step's was)."""
        opt = self.optimizers()
        if isinstance(batch, TensorDict):
            total = self.step_loss(batch)
            opt.zero_grad()
            self.manual_backward(total)
            opt.step()
            return total
        # Lightning's hooks around every backward and step cost more than this MLP's step at batch 32; none
        # is needed here (checked above), so only the step count is kept as LightningOptimizer.step keeps it.
        optimizer, losses = opt.optimizer, []
        for b in batch:
            total = self.step_loss(b)
            optimizer.zero_grad()
            total.backward()
            opt._on_before_step()
            optimizer.step()
            opt._on_after_step()
            losses.append(total.detach())
        return torch.stack(losses).sum()

    def configure_optimizers(self) -> torch.optim.Optimizer:
        h = self.hparams
        return make_adam(self.parameters(), lr=h.lr, betas=h.betas, eps=h.eps, weight_decay=h.weight_decay)

    def on_fit_start(self) -> None:
        self._strategies = None

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        # Checkpoints written before this module optimised by hand count their steps under Lightning's automatic
        # loop; carry the count over, or a resumed run would restart its global step (and log steps) at 0.
        loop = checkpoint.get("loops", {}).get("fit_loop", {})
        auto = loop.get("epoch_loop.automatic_optimization.optim_progress", {}).get("optimizer", {}).get("step")
        manual = loop.get("epoch_loop.manual_optimization.optim_step_progress")
        if auto and manual and manual["total"]["completed"] == 0 and auto["total"]["completed"] > 0:
            manual["total"] = dict(auto["total"])
            manual["current"] = dict(auto["current"])

    def transfer_batch_to_device(self, batch: Any, device: torch.device, dataloader_idx: int) -> Any:
        if device.type == "cpu":
            return batch
        if isinstance(batch, list):
            return [b if b.device == device else b.to(device) for b in batch]
        return batch if batch.device == device else batch.to(device)
