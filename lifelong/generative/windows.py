"""From flat demonstrations to generator training samples (single states or windows of consecutive frames)."""

from __future__ import annotations

import torch
from tensordict import TensorDict

from configs.keys import OBS, TASK, TIMESTEP, TRAJECTORY


def task_column(td: TensorDict) -> torch.Tensor | None:
    """The task ids of ``td``, or None if it has none."""
    return td[TASK] if TASK in td else None


def make_windows(demos: TensorDict, window: int) -> TensorDict:
    """Generator training samples from flat demonstrations.

    Args:
        demos: flat steps with ``"observation"`` ``[N, obs_dim]``, ``"timestep"`` ``[N]`` (0-based),
            ``"trajectory"`` ``[N]`` (needed for windows > 1) and ``"task_id"`` ``[N]`` (0 if absent);
            e.g. ``envs.metaworld.collect_demonstrations`` output or ``trainer.datamodule.bucket_data(i)``.
        window: 1: the states themselves; W > 1: for every frame of every trajectory, the W consecutive frames
            starting there (trajectories are told apart by ``(task, trajectory)``). Windows running past the end
            of their trajectory are padded by repeating its last frame, so every frame starts one window and the
            sample count equals the step count (the reference code kept only full windows).

    Returns:
        TensorDict ``[N]`` with ``"observation"`` (``[N, obs_dim]`` or ``[N, W, obs_dim]``), ``"timestep"`` (of the
        window's first frame) and ``"task_id"`` (long).

    Examples:
        >>> td = TensorDict({"observation": torch.arange(5.).unsqueeze(1), "timestep": torch.tensor([0, 1, 2, 0, 1]),
        ...                  "trajectory": torch.tensor([0, 0, 0, 1, 1])}, batch_size=[5])
        >>> make_windows(td, 2)["observation"][..., 0].tolist()
        [[0.0, 1.0], [1.0, 2.0], [2.0, 2.0], [3.0, 4.0], [4.0, 4.0]]
    """
    if int(window) != window or window < 1:
        raise ValueError(f"window must be a positive integer, got {window!r}")
    missing = [k for k in (OBS, TIMESTEP) if k not in demos]
    if missing:
        raise KeyError(f"demonstrations lack {missing}; they have {sorted(demos.keys())}")
    n = demos.shape[0]
    obs = demos[OBS]
    if obs.dim() != 2:
        raise ValueError(f"demonstration observations must be [N, obs_dim], got {tuple(obs.shape)}")
    task = task_column(demos)
    task = torch.zeros(n, dtype=torch.long) if task is None else task.long()
    timestep = demos[TIMESTEP].long()
    if window == 1:
        return TensorDict({OBS: obs.float(), TIMESTEP: timestep, TASK: task}, batch_size=[n])
    if TRAJECTORY not in demos:
        raise KeyError(f"windows of {window} frames need the 'trajectory' key; demonstrations have "
                       f"{sorted(demos.keys())}")
    traj = demos[TRAJECTORY].long()
    # Sort by (task, trajectory, timestep) so each trajectory is one contiguous run.
    key = (task * (traj.max() + 1) + traj) * (timestep.max() + 1) + timestep
    order = torch.argsort(key, stable=True)
    traj_key = (task * (traj.max() + 1) + traj)[order]
    new_run = torch.ones(n, dtype=torch.bool)
    new_run[1:] = traj_key[1:] != traj_key[:-1]
    run_id = torch.cumsum(new_run.long(), 0) - 1
    run_end = torch.zeros(int(run_id[-1]) + 1, dtype=torch.long).scatter_reduce(
        0, run_id, torch.arange(n), reduce="amax", include_self=False)
    last = run_end[run_id]  # sorted position of each frame's trajectory's last frame
    pos = torch.arange(n)[:, None] + torch.arange(window)[None, :]
    pos = torch.minimum(pos, last[:, None])
    frames = obs[order].float()[pos]  # [N, W, obs_dim]
    return TensorDict({OBS: frames, TIMESTEP: timestep[order], TASK: task[order]}, batch_size=[n])
