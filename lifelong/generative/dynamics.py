"""CRIL's dynamics model (Gao et al. 2021): an MLP ``(s, a) -> s'`` predicting the change ``s' - s``.

CRIL replays trajectories by sampling start states from a generator and rolling them out autoregressively with
the previous learner and this model. Interface used by the ``cril`` strategy:

* ``DynamicsModel(obs_dim, act_dim, hidden, *, layers=3, num_tasks=0)``;
* ``.loss(batch)`` with ``"observation"``, ``"action"``, ``"next_observation"`` (and ``"task_id"`` when
  ``num_tasks > 0``): MSE of the normalised delta;
* ``.fit(data, steps=..., batch_size=..., lr=..., seed=...)``: :func:`train_side_model`, the seeded, resumable
  training loop CRIL's strategy also runs (batches from ``(seed, step)``, global RNG untouched), normaliser
  refitted on each call's data;
* ``.rollout(start_states, policy, steps, task=None)``: ``policy(obs [n, obs_dim]) -> actions [n, act_dim]``;
  returns a TensorDict ``[n, steps]`` with ``"observation"`` (the first is the start state), ``"action"``,
  ``"timestep"``.

:func:`transitions` builds ``(s, a, s')`` from flat demonstrations (consecutive steps of one trajectory).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from tensordict import TensorDict
from torch import nn

from configs.keys import ACTION, NEXT_OBS, OBS, TASK, TIMESTEP, TRAJECTORY
from lifelong.data import derive_seed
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


class DynamicsModel(nn.Module):
    """``s' = s + std_delta * MLP([norm(s), a, task one-hot])``.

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

    def fit_normaliser(self, batch: TensorDict, *, force: bool = False) -> None:
        """State mean/std (floored at 1e-2) and delta std (floored at 1e-4); a no-op once fitted unless ``force``.

        :func:`train_side_model` refits it at every bucket of CRIL, on the bucket's real and replayed transitions.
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

    def fit(self, data: TensorDict, *, steps: int, batch_size: int = 256, lr: float = 1e-3,
            seed: int = 0) -> list[float]:
        """Train ``steps`` Adam steps on ``data`` (:func:`train_side_model`: batches drawn from ``(seed, step)``,
        the normaliser refitted on ``data``); returns the losses."""
        losses: list[float] = []
        train_side_model(self, data, steps=steps, batch_size=batch_size, lr=lr, seed=seed,
                         device=self.obs_mean.device, on_step=lambda step, loss: losses.append(float(loss)))
        return losses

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


def train_side_model(model: nn.Module, data: TensorDict, *, steps: int, batch_size: int, lr: float, seed: int,
                     ckpt: Path | None = None, device: torch.device | str = "cpu", save_every: int = 500,
                     logger: Any = None, log_prefix: str = "dynamics", log_every: int = 50, log_offset: int = 0,
                     on_step: Callable[[int, torch.Tensor], None] | None = None) -> nn.Module:
    """The training loop of a side model that is not a LightningModule (CRIL's dynamics model): Adam steps on
    ``model.loss(batch)``, resumable bit for bit.

    Step ``i`` draws its batch (with replacement) from a generator seeded by ``(seed, i)``, never from the global
    RNG, so a resumed training draws the batches the uninterrupted one would have. With ``ckpt`` the weights,
    optimiser and step are saved there every ``save_every`` steps and at the end (atomically), and a call that
    finds it continues from it; without it the loop starts afresh. A model with ``fit_normaliser`` has it refitted
    on ``data`` when the loop starts at step 0 (a resumed loop keeps the statistics its checkpoint holds). With a
    ``logger`` (anything with Lightning's ``log_metrics``) ``<log_prefix>/loss`` is logged every ``log_every``
    steps at step ``log_offset + i``; ``on_step(i, loss)`` is called after every step.

    Returns:
        ``model``, in eval mode.
    """
    from configs.integrity import read_torch
    from configs.run import atomic_file
    from lifelong.learner import make_adam

    n = data.shape[0]
    if n == 0:
        raise ValueError("the side model has no data to train on")
    model.to(device)
    opt = make_adam(model.parameters(), lr=lr, betas=(0.9, 0.999), eps=1e-8, weight_decay=0.0)
    step = 0
    if ckpt is not None and Path(ckpt).is_file():
        state = read_torch(ckpt)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        step = int(state["step"])
    data = data.to(device)
    if hasattr(model, "fit_normaliser") and step == 0:
        model.fit_normaliser(data, force=True)
    model.train()
    rows = min(int(batch_size), n)
    while step < steps:
        g = torch.Generator().manual_seed(derive_seed(seed, "dynamics-step", step))
        loss = model.loss(data[torch.randint(0, n, (rows,), generator=g).to(device)])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        if hasattr(model, "steps_trained"):
            model.steps_trained += 1
        if on_step is not None:
            on_step(step, loss.detach())
        if logger is not None and step % max(1, int(log_every)) == 0:
            logger.log_metrics({f"{log_prefix}/loss": float(loss.detach()), f"{log_prefix}/step": float(step)},
                               step=int(log_offset) + step)
        if ckpt is not None and (step % save_every == 0 or step == steps):
            with atomic_file(ckpt) as f:
                torch.save({"model": model.state_dict(), "optimizer": opt.state_dict(), "step": step}, f)
    model.eval()
    return model
