"""CRIL's dynamics model (Gao et al. 2021): an MLP ``(s, a) -> s'`` predicting the change ``s' - s``.

CRIL replays trajectories by sampling start states from a generator and rolling them out autoregressively with
the previous learner and this model. Interface used by the ``cril`` strategy:

* ``DynamicsModel(obs_dim, act_dim, hidden, *, layers=3, num_tasks=0)``;
* ``.loss(batch)`` with ``"observation"``, ``"action"``, ``"next_observation"`` (and ``"task_id"`` when
  ``num_tasks > 0``): MSE of the normalised delta;
* ``.fit(data, steps=..., batch_size=..., lr=..., seed=...)``: :func:`train_dynamics`, which CRIL's strategy runs
  with a checkpoint folder: the side models' one loop (:func:`lifelong.generative.train.fit_steps`: batches from
  ``(seed, step)``, global RNG untouched, resumable bit for bit), normaliser refitted on each call's data;
* ``.rollout(start_states, policy, steps, task=None)``: ``policy(obs [n, obs_dim]) -> actions [n, act_dim]``;
  returns a TensorDict ``[n, steps]`` with ``"observation"`` (the first is the start state), ``"action"``,
  ``"timestep"``.

:func:`transitions` builds ``(s, a, s')`` from flat demonstrations (consecutive steps of one trajectory).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import torch
import torch.nn.functional as F
from tensordict import TensorDict
from torch import nn

from configs.keys import ACTION, NEXT_OBS, OBS, TASK, TIMESTEP, TRAJECTORY
from lifelong.generative.windows import task_column


def transitions(demos: TensorDict) -> TensorDict:
    """``(observation, action, next_observation, task)`` of every step that has a successor in its trajectory.

    ``demos`` are flat steps (``"observation"``, ``"action"``, ``"timestep"``, ``"trajectory"``, optionally
    ``"task_id"``), in trajectory order as ``envs.metaworld.collect_demonstrations`` writes them.
    """
    traj = demos[TRAJECTORY]
    task = task_column(demos)
    task = torch.zeros_like(traj) if task is None else task
    same = (traj[1:] == traj[:-1]) & (task[1:] == task[:-1]) & (demos[TIMESTEP][1:] == demos[TIMESTEP][:-1] + 1)
    idx = torch.nonzero(same).squeeze(1)
    return TensorDict({OBS: demos[OBS][idx], ACTION: demos[ACTION][idx], NEXT_OBS: demos[OBS][idx + 1],
                       TASK: task[idx].long()},
                      batch_size=[idx.numel()])


class DynamicsModel(pl.LightningModule):
    """``s' = s + std_delta * MLP([norm(s), a, task one-hot])``, a LightningModule trained by :func:`train_dynamics`.

    Args:
        obs_dim: state size.
        act_dim: action size.
        hidden: hidden width.
        layers: hidden layers.
        num_tasks: task one-hot size (0: unconditioned).

    Examples:
        >>> m = DynamicsModel(3, 2, 16)
        >>> out = m.rollout(torch.zeros(4, 3), lambda s: torch.ones(s.shape[0], 2), steps=5)
        >>> out["observation"].shape, out["action"].shape
        (torch.Size([4, 5, 3]), torch.Size([4, 5, 2]))
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: int = 256, *, layers: int = 3, num_tasks: int = 0) -> None:
        super().__init__()
        self.obs_dim, self.act_dim, self.num_tasks = int(obs_dim), int(act_dim), int(num_tasks)
        mods: list[nn.Module] = []
        d = self.obs_dim + self.act_dim + self.num_tasks
        for _ in range(layers):
            mods += [nn.Linear(d, hidden), nn.ReLU()]
            d = hidden
        mods.append(nn.Linear(d, self.obs_dim))
        self.net = nn.Sequential(*mods)
        self.register_buffer("obs_mean", torch.zeros(self.obs_dim))
        self.register_buffer("obs_std", torch.ones(self.obs_dim))
        self.register_buffer("delta_std", torch.ones(self.obs_dim))
        self.register_buffer("norm_fitted", torch.tensor(False))
        self.register_buffer("steps_trained", torch.tensor(0, dtype=torch.long))
        self.lr, self.log_every = 1e-3, 50  # set by train_dynamics
        self.train_logger: Any = None  # set by the training loop
        self.log_prefix = "dynamics"
        self.loss_history: list[float] | None = None  # filled by fit()

    def fit_normaliser(self, batch: TensorDict, *, force: bool = False) -> None:
        """State mean/std (floored at 1e-2) and delta std (floored at 1e-4); a no-op once fitted unless ``force``.

        :func:`train_dynamics` refits it at every bucket of CRIL, on the bucket's real and replayed transitions.
        """
        if bool(self.norm_fitted) and not force:
            return
        s, s2 = batch[OBS].float(), batch[NEXT_OBS].float()
        self.obs_mean.copy_(s.mean(0))
        self.obs_std.copy_(s.std(0, unbiased=False).clamp_min(1e-2))
        self.delta_std.copy_((s2 - s).std(0, unbiased=False).clamp_min(1e-4))
        self.norm_fitted.fill_(True)

    def _inputs(self, obs: torch.Tensor, action: torch.Tensor, task: torch.Tensor | None) -> torch.Tensor:
        parts = [(obs - self.obs_mean) / self.obs_std, action]
        if self.num_tasks:
            if task is None:
                raise KeyError(f"a task-conditioned dynamics model ({self.num_tasks} tasks) needs {TASK!r}")
            parts.append(F.one_hot(task.long(), self.num_tasks).to(obs.dtype))
        return torch.cat(parts, dim=-1)

    def forward(self, obs: torch.Tensor, action: torch.Tensor, task: torch.Tensor | None = None) -> torch.Tensor:
        """The predicted next state."""
        return obs + self.delta_std * self.net(self._inputs(obs, action, task))

    def loss(self, batch: TensorDict) -> torch.Tensor:
        """MSE between predicted and true normalised deltas."""
        s, a, s2 = batch[OBS].float(), batch[ACTION].float(), batch[NEXT_OBS].float()
        pred = self.net(self._inputs(s, a, task_column(batch)))
        return F.mse_loss(pred, (s2 - s) / self.delta_std)

    def training_step(self, batch: TensorDict, batch_idx: int) -> torch.Tensor:
        loss = self.loss(batch)
        step = int(self.steps_trained) + 1  # the step being taken (counted after the optimiser step)
        if self.loss_history is not None:
            self.loss_history.append(float(loss.detach()))
        if self.train_logger is not None and step % max(1, int(self.log_every)) == 0:
            self.train_logger.log_metrics({f"{self.log_prefix}/loss": float(loss.detach()),
                                           f"{self.log_prefix}/step": float(step)}, step=step)
        return loss

    def optimizer_step(self, *args: Any, **kwargs: Any) -> None:
        super().optimizer_step(*args, **kwargs)
        self.steps_trained += 1  # before callbacks' on_train_batch_end, where the loop checkpoints

    def configure_optimizers(self):
        from lifelong.learner import make_adam

        return make_adam(self.net.parameters(), lr=self.lr, betas=(0.9, 0.999), eps=1e-8, weight_decay=0.0)

    def fit(self, data: TensorDict, *, steps: int, batch_size: int = 256, lr: float = 1e-3,
            seed: int = 0) -> list[float]:
        """Train ``steps`` Adam steps on ``data`` (:func:`train_dynamics` without a checkpoint); returns the
        losses."""
        self.loss_history = []
        try:
            train_dynamics(self, data, steps=steps, batch_size=batch_size, lr=lr, seed=seed,
                           accelerator=self.obs_mean.device.type)
            return self.loss_history
        finally:
            self.loss_history = None

    @torch.no_grad()
    def rollout(
        self,
        start_states: torch.Tensor,
        policy: Callable[[torch.Tensor], torch.Tensor],
        steps: int,
        task: torch.Tensor | None = None,
    ) -> TensorDict:
        """Roll ``steps`` states out from ``start_states`` autoregressively (all rows in one batch per step).

        Returns:
            TensorDict ``[n, steps]``: ``"observation"`` (index 0 = the start state), ``"action"`` (the policy's
            action at each state), ``"timestep"`` (0..steps-1).
        """
        dev = self.obs_mean.device
        s = start_states.to(dev).float()
        n = s.shape[0]
        obs, acts = [], []
        for j in range(int(steps)):
            a = torch.as_tensor(policy(s), dtype=torch.float32).to(dev)
            obs.append(s)
            acts.append(a)
            if j + 1 < steps:
                s = self(s, a, None if task is None else task.to(dev))
        return TensorDict({OBS: torch.stack(obs, 1), ACTION: torch.stack(acts, 1),
                           TIMESTEP: torch.arange(int(steps), device=dev).expand(n, int(steps))},
                          batch_size=[n, int(steps)])


def train_dynamics(model: DynamicsModel, data: TensorDict, *, steps: int, batch_size: int, lr: float, seed: int,
                   ckpt_dir: str | Path | None = None, accelerator: str = "auto", ckpt_every: int = 500,
                   logger: Any = None, log_prefix: str = "dynamics", log_every: int = 50,
                   precision: str = "32-true") -> DynamicsModel:
    """Train ``steps`` Adam steps of ``model.loss`` on ``data`` through the side models' one loop
    (:func:`lifelong.generative.train.fit_steps`).

    Step ``i`` draws ``batch_size`` rows (with replacement) from a generator seeded by ``(seed, i)``. With
    ``ckpt_dir`` the loop checkpoints there every ``ckpt_every`` steps and a call that finds a checkpoint continues
    from it. The normaliser is refitted on ``data`` when the loop starts at step 0 (a resumed loop keeps the
    statistics its checkpoint holds). ``<log_prefix>/loss`` goes to ``logger`` every ``log_every`` steps at the
    model's total step count. ``precision`` is the loop's Lightning precision (the run's ``trainer.precision``).

    Returns:
        ``model``, in eval mode.
    """
    from lifelong.generative.train import RowBatches, fit_steps

    n = data.shape[0]
    if n == 0:
        raise ValueError("the dynamics model has no data to train on")
    data = data.to("cpu")
    model.lr, model.log_every = float(lr), int(log_every)
    return fit_steps(model, lambda start: RowBatches(data, rows=batch_size, seed=seed, start=start, steps=steps,
                                                     name="dynamics-step"),
                     steps=steps, ckpt_dir=ckpt_dir, seed=seed, num_samples=n, key="train_dynamics",
                     accelerator=accelerator, logger=logger, log_prefix=log_prefix, ckpt_every=ckpt_every,
                     fresh=lambda: model.fit_normaliser(data, force=True), precision=precision)
