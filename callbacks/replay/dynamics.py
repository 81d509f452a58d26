"""CRIL's side model: training the dynamics model ``(s, a) -> s'`` on a bucket's real and replayed transitions.

The model itself is :class:`lifelong.generative.dynamics.DynamicsModel`; this is its resumable training loop.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict

from callbacks.replay.artifacts import save_atomic
from configs.integrity import read_torch
from configs.keys import ACTION


def clipped_transitions(td: TensorDict) -> TensorDict:
    """``(observation, action, next_observation, task)`` of consecutive steps, actions clipped to [-1, 1].

    The environment clips every action it executes, and the learner labels replay with clipped actions, so the
    dynamics model learns the effect of the actions it will be rolled out with.
    """
    from lifelong.generative.dynamics import transitions

    out = transitions(td)
    out.set(ACTION, out[ACTION].clamp(-1.0, 1.0))
    return out


def train_dynamics(model: torch.nn.Module, data: TensorDict, *, steps: int, batch_size: int, lr: float, ckpt: Path,
                   seed: int, device: torch.device | str = "cpu", save_every: int = 500, logger: Any = None,
                   log_prefix: str = "dynamics", log_every: int = 50, log_offset: int = 0) -> torch.nn.Module:
    """Train a dynamics model on transitions with Adam, resumable from ``ckpt`` (saved every ``save_every`` steps).

    Batches are drawn from a generator seeded by ``seed`` whose state is saved with the weights, so a resumed
    training draws the batches the uninterrupted one would have. With a ``logger`` (anything with Lightning's
    ``log_metrics``), ``<log_prefix>/loss`` is logged every ``log_every`` steps at step ``log_offset + step``.
    """
    from lifelong.learner import make_adam

    model.to(device)
    model.train()
    opt = make_adam(model.parameters(), lr=lr, betas=(0.9, 0.999), eps=1e-8, weight_decay=0.0)
    g = torch.Generator().manual_seed(int(seed))
    step = 0
    if ckpt.is_file():
        state = read_torch(ckpt)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        g.set_state(state["rng"])
        step = int(state["step"])
    n = data.shape[0]
    if n == 0:
        raise ValueError("the dynamics model has no transitions to train on")
    data = data.to(device)
    if hasattr(model, "fit_normaliser") and step == 0:
        model.fit_normaliser(data, force=True)  # every bucket, on its real and replayed transitions (a resumed
        # training keeps the statistics it started with: they are in the checkpoint)
    while step < steps:
        idx = torch.randint(n, (min(batch_size, n),), generator=g).to(device)
        loss = model.loss(data[idx])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        if logger is not None and step % max(1, int(log_every)) == 0:
            logger.log_metrics({f"{log_prefix}/loss": float(loss.detach()), f"{log_prefix}/step": float(step)},
                               step=int(log_offset) + step)
        if step % save_every == 0 or step == steps:
            save_atomic({"model": model.state_dict(), "optimizer": opt.state_dict(), "rng": g.get_state(),
                          "step": step}, ckpt)
    model.eval()
    return model
