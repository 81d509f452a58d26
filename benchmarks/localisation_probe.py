"""Can the Nature CNN locate things at the Memory Gym frame sizes? A linear readout on its features, trained briefly.

Two readouts, each at frame sizes 84 (the thesis') and 42 (the ``small`` preset's 2x2 block means):

- **Mystery Path, the agent's cell** (classification over the 7x7 grid): frames of the expert's episodes, labelled
  with the cell each shows the agent on. Whatever the policy is to do on this task starts from where the agent is.
- **Searing Spotlights, the coin's position** (regression) on the first frame ``o_0``, the only time before the
  lights go off that the agent sees it: the policy has to read it there and carry it. The error is the mean
  Euclidean distance in the 84x84 frame's pixels at both sizes, beside the error of always guessing the mean.

The encoder is :class:`memory.embedders.NatureCNN` with a ``Linear`` on its ``d_model`` features, trained together
(as imitation trains it; ``--frozen`` trains the readout only, on a randomly initialised encoder) with Adam for
``--steps`` steps of ``--batch`` frames, then scored on held-out frames (other episodes, other seeds).

Usage::

    python benchmarks/localisation_probe.py                     # 600 steps of 64, both tasks, both sizes
    python benchmarks/localisation_probe.py --steps 200 --tasks mystery-path
    python benchmarks/localisation_probe.py --tasks searing-spotlights --coin cell --lr 1e-3
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from torch import nn

from envs.memorygym import LocalMemoryGymEnv, rollout_expert
from envs.memorygym.common import shrink
from memory.embedders import NatureCNN

TASKS = ("mystery-path", "searing-spotlights")
SIZES = (84, 42)


def mystery_path_frames(episodes: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """84x84 frames, the agent's cell index (``y * 7 + x``) in each and the episode each comes from."""
    frames, cells, group = [], [], []
    for i in range(episodes):
        episode, expert = rollout_expert("mystery-path", seed=seed + i)
        grid = int(expert.size)
        frames.append(episode.observations)
        cells.extend(y * grid + x for x, y in expert.cells[: len(episode)])
        group.extend([i] * len(episode))
    return np.concatenate(frames), np.asarray(cells, np.int64), np.asarray(group)


def coin_frames(count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """First frames ``o_0`` of Searing Spotlights and the coin's centre in them (84x84 pixels)."""
    env = LocalMemoryGymEnv("searing-spotlights")
    frames, coins = [], []
    try:
        for i in range(count):
            obs, _ = env.reset(seed=seed + i)
            frames.append(obs)
            coins.append([float(v) for v in env.raw.coins[0].location[:2]])
    finally:
        env.close()
    return np.stack(frames), np.asarray(coins, np.float32)


class Probe(nn.Module):
    def __init__(self, frame_size: int, outputs: int, d_model: int, frozen: bool) -> None:
        super().__init__()
        self.encoder = NatureCNN(d_model=d_model, frame_size=frame_size)
        self.encoder.requires_grad_(not frozen)
        self.readout = nn.Linear(d_model, outputs)

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        return self.readout(self.encoder(frames))


def fit(train_x, train_y, test_x, test_y, *, kind: str, args) -> tuple[float, float]:
    """Train a probe; return its held-out score (accuracy, or mean pixel error) and seconds per training step."""
    torch.manual_seed(args.seed)
    outputs = int(train_y.max()) + 1 if kind == "class" else 2
    probe = Probe(train_x.shape[1], outputs, args.d_model, args.frozen)
    params = [p for p in probe.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=args.lr)
    x, y = torch.as_tensor(train_x), torch.as_tensor(train_y)
    # Coordinates scaled to about [-1, 1] so one learning rate suits both readouts.
    scale = 42.0
    g = torch.Generator().manual_seed(args.seed)
    started = time.perf_counter()
    for _ in range(args.steps):
        idx = torch.randint(0, len(x), (args.batch,), generator=g)
        out = probe(x[idx])
        if kind == "class":
            loss = nn.functional.cross_entropy(out, y[idx])
        else:
            loss = nn.functional.mse_loss(out, (y[idx] - scale) / scale)
        opt.zero_grad()
        loss.backward()
        opt.step()
    per_step = (time.perf_counter() - started) / max(1, args.steps)
    probe.eval()
    with torch.no_grad():
        out = torch.cat([probe(torch.as_tensor(test_x[i : i + 256])) for i in range(0, len(test_x), 256)])
    if kind == "class":
        score = float((out.argmax(-1) == torch.as_tensor(test_y)).float().mean())
    else:
        score = float((out * scale + scale - torch.as_tensor(test_y)).norm(dim=-1).mean())
    return score, per_step


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=600, help="training steps per probe (default 600)")
    p.add_argument("--batch", type=int, default=64, help="frames per step (default 64)")
    p.add_argument("--lr", type=float, default=3e-4,
                   help="Adam learning rate (default 3e-4; at 1e-3 the coin-position regression settles on the mean)")
    p.add_argument("--d-model", type=int, default=128,
                   help="the encoder's output width (default 128, the small preset's)")
    p.add_argument("--frozen", action="store_true", help="train the readout only, on a randomly initialised encoder")
    p.add_argument("--tasks", default=",".join(TASKS), help=f"comma-separated, of {', '.join(TASKS)}")
    p.add_argument("--sizes", default=",".join(map(str, SIZES)), help="comma-separated frame sizes (84, 42)")
    p.add_argument("--episodes", type=int, default=120, help="Mystery Path expert episodes (default 120)")
    p.add_argument("--frames", type=int, default=3000, help="Searing Spotlights first frames (default 3000)")
    p.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    p.add_argument("--coin", choices=("position", "cell"), default="position",
                   help="Searing Spotlights readout: the coin's position (regression, default) or its cell of a 6x6 "
                        "grid of 14-pixel cells (classification)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    sizes = [int(s) for s in args.sizes.split(",")]
    tasks = [t for t in args.tasks.split(",") if t]
    for task in tasks:
        if task not in TASKS:
            p.error(f"unknown task {task!r}; choose from {', '.join(TASKS)}")
    print(f"steps {args.steps}, batch {args.batch}, encoder {'frozen' if args.frozen else 'trained'}, "
          f"d_model {args.d_model}")
    for task in tasks:
        if task == "mystery-path":
            frames, labels, group = mystery_path_frames(args.episodes, 10_000 + args.seed)
            test = group >= int(args.episodes * 0.8)
            majority = np.bincount(labels[~test]).argmax()
            print(f"mystery-path agent cell: {int((~test).sum())} train / {int(test.sum())} test frames, "
                  f"majority cell {float((labels[test] == majority).mean()):.1%}")
            kind = "class"
        else:
            frames, labels = coin_frames(args.frames, 20_000 + args.seed)
            test = np.arange(len(frames)) >= int(len(frames) * 0.8)
            if args.coin == "cell":
                cell = np.clip(labels // 14, 0, 5).astype(np.int64)
                labels = cell[:, 1] * 6 + cell[:, 0]
                majority = np.bincount(labels[~test]).argmax()
                print(f"searing-spotlights coin cell on o_0 (6x6): {int((~test).sum())} train / {int(test.sum())} "
                      f"test frames, majority cell {float((labels[test] == majority).mean()):.1%}")
                kind = "class"
            else:
                chance = float(np.linalg.norm(labels[test] - labels[~test].mean(0), axis=1).mean())
                print(f"searing-spotlights coin on o_0: {int((~test).sum())} train / {int(test.sum())} test frames, "
                      f"guessing the mean: {chance:.1f} px")
                kind = "regress"
        for size in sizes:
            x = np.stack([shrink(f, size) for f in frames])
            score, per_step = fit(x[~test], labels[~test], x[test], labels[test], kind=kind, args=args)
            what = f"accuracy {score:.1%}" if kind == "class" else f"error {score:.1f} px (84x84 pixels)"
            print(f"  {size}x{size}: {what}, {per_step * 1e3:.0f} ms/step")


if __name__ == "__main__":
    main()
