"""The thesis' toy experiment (chapter 2, its first figure): imitate an agent's 2-D path with sharp turns.

Many noisy demonstrations of one zig-zag path (Gaussian noise on every point) train three generative-replay
generators, and each generates trajectories of the path's length:

* **CRIL**: a start-state generator (diffusion, i.i.d.) plus a dynamics model (s, a) -> s' and a behavioural-
  cloning policy s -> a, both learnt from the demonstrations' transitions, rolled out autoregressively;
* **DGR**: a diffusion generator of i.i.d. states (no timestep), its samples taken in the order drawn;
* **t-DGR**: a diffusion generator conditioned on the timestep j, sampled at j = 0..L-1.

Reported per method: the per-timestep distance (mean over generated trajectories of |generated point j - true
path point j|), its mean over j, and coverage (the fraction of path points j with some generated point within
2 noise standard deviations, whatever its j). The thesis' picture: t-DGR follows the turns, DGR covers the path
but without order (large per-timestep distance, gaps), CRIL drifts off after a turn.

    python -m lifelong.toy --out runs/toy --preset smoke|small|paper [--seed 0]

Writes ``toy.png`` (the ground truth beside each method's trajectories, colour from dark to light along j, and
the per-timestep distance of the three methods against j) and
``toy.json`` (the figures above, per timestep and summarised) into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from tensordict import TensorDict
from torch import nn

from configs.cli import CommandParser, help_text
from configs.errors import SEED_MAX, int_at_least
from configs.keys import ACTION, OBS, TASK, TIMESTEP, TRAJECTORY
from lifelong.generative import (
    DynamicsModel,
    Generator,
    GeneratorConfig,
    train_generator,
    transitions,
)

PRESETS = {
    # sizes only: demonstrations, generator steps, dynamics/policy steps, network width
    "smoke": {"demos": 100, "gen_steps": 300, "aux_steps": 300, "unet_dim": 16, "diffusion_steps": 50},
    "small": {"demos": 200, "gen_steps": 2000, "aux_steps": 2000, "unet_dim": 32, "diffusion_steps": 100},
    "paper": {"demos": 500, "gen_steps": 10000, "aux_steps": 5000, "unet_dim": 64, "diffusion_steps": 1000},
}
# Hairpin turns: each row runs back 0.25 from the last, so near a turn close-by points move in opposite directions.
WAYPOINTS = torch.tensor([[0, 0], [2, 0], [2, 0.25], [0, 0.25], [0, 0.5], [2, 0.5], [2, 0.75]], dtype=torch.float32)
NOISE = 0.04


def true_path(length: int = 60) -> torch.Tensor:
    """``length`` points evenly spaced along the zig-zag through :data:`WAYPOINTS` (90-degree turns)."""
    seg = WAYPOINTS[1:] - WAYPOINTS[:-1]
    seg_len = seg.norm(dim=1)
    cum = torch.cat([torch.zeros(1), seg_len.cumsum(0)])
    s = torch.linspace(0, float(cum[-1]), length)
    idx = torch.clamp(torch.searchsorted(cum, s, right=True) - 1, 0, len(seg) - 1)
    frac = ((s - cum[idx]) / seg_len[idx]).unsqueeze(1)
    return WAYPOINTS[idx] + frac * seg[idx]


def demonstrations(n: int, path: torch.Tensor, seed: int) -> TensorDict:
    """``n`` noisy copies of ``path``: point j + N(0, NOISE^2 I); action j = the clean step to point j+1."""
    g = torch.Generator().manual_seed(seed)
    L = path.shape[0]
    obs = path.unsqueeze(0) + NOISE * torch.randn(n, L, 2, generator=g)
    step = torch.cat([path[1:] - path[:-1], torch.zeros(1, 2)])
    return TensorDict({OBS: obs.reshape(-1, 2), ACTION: step.repeat(n, 1), TIMESTEP: torch.arange(L).repeat(n),
                       TRAJECTORY: torch.arange(n).repeat_interleave(L), TASK: torch.zeros(n * L, dtype=torch.long)},
                      batch_size=[n * L])


def _policy(demos: TensorDict, steps: int, seed: int) -> nn.Module:
    # Behavioural cloning s -> a (CRIL's learner), a small MLP.
    torch.manual_seed(seed)
    net = nn.Sequential(nn.Linear(2, 128), nn.ReLU(), nn.Linear(128, 128), nn.ReLU(), nn.Linear(128, 2))
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    g = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        b = demos[torch.randint(0, demos.shape[0], (256,), generator=g)]
        loss = F.mse_loss(net(b[OBS]), b[ACTION])
        opt.zero_grad()
        loss.backward()
        opt.step()
    return net.eval()


def per_timestep_distance(traj: torch.Tensor, path: torch.Tensor) -> torch.Tensor:
    """``[L]``: mean over trajectories ``[n, L, 2]`` of the distance of generated point j to path point j."""
    return (traj - path.unsqueeze(0)).norm(dim=-1).mean(0)


def coverage(traj: torch.Tensor, path: torch.Tensor, radius: float = 2 * NOISE) -> float:
    """Fraction of path points with at least one generated point (any j) within ``radius``."""
    d = torch.cdist(path, traj.reshape(-1, 2))
    return float((d.min(1).values < radius).float().mean())


def run(out: Path, preset: str, seed: int, n_traj: int = 20, progress: bool = False) -> dict:
    """Train the three methods, write ``toy.png`` and ``toy.json`` under ``out``; return the summary."""
    p = PRESETS[preset]
    out.mkdir(parents=True, exist_ok=True)
    path = true_path()
    L = path.shape[0]
    demos = demonstrations(p["demos"], path, seed)
    cfg = {"diffusion_steps": p["diffusion_steps"], "sampler": "ddim", "sample_steps": min(20, p["diffusion_steps"]),
           "unet_dim": p["unet_dim"], "unet_mults": (1, 2, 2, 2), "batch_size": 128, "lr": 1e-3, "ema_start": 0,
           "ema_every": 1, "ema_decay": 0.99, "std_floor": 0.01}
    timings, trajs = {}, {}
    ckpt = out / "ckpt" / f"{preset}-seed{seed}"  # resumable per preset and seed; a rerun reuses finished training
    t0 = time.perf_counter()
    torch.manual_seed(seed)  # each network's initial weights, so a seed gives the same figures in any folder
    tdgr = Generator(GeneratorConfig(**cfg), obs_dim=2, num_tasks=1, max_timestep=L, meta={"toy": "zigzag"})
    train_generator(tdgr, demos, steps=p["gen_steps"], ckpt_dir=ckpt / "tdgr", seed=seed, progress=progress)
    cond = TensorDict({TIMESTEP: torch.arange(L).repeat(n_traj)}, batch_size=[n_traj * L])
    trajs["t-DGR"] = tdgr.sample(condition=cond, seed=seed)[OBS].reshape(n_traj, L, 2).cpu()
    timings["t-DGR"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    torch.manual_seed(seed + 1)
    dgr = Generator(GeneratorConfig(**cfg, timestep_conditioned=False), obs_dim=2, num_tasks=1, max_timestep=L)
    train_generator(dgr, demos.exclude(TIMESTEP), steps=p["gen_steps"], ckpt_dir=ckpt / "dgr",
                    seed=seed, progress=progress)
    trajs["DGR"] = dgr.sample(n_traj * L, seed=seed)[OBS].reshape(n_traj, L, 2).cpu()
    timings["DGR"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    starts = demos[demos[TIMESTEP] == 0]
    torch.manual_seed(seed + 2)
    start_gen = Generator(GeneratorConfig(**cfg, timestep_conditioned=False), obs_dim=2, num_tasks=1, max_timestep=L)
    train_generator(start_gen, starts.exclude(TIMESTEP), steps=p["gen_steps"], ckpt_dir=ckpt / "cril",
                    seed=seed, progress=progress)
    torch.manual_seed(seed + 3)
    dyn = DynamicsModel(2, 2, 128)
    dyn.fit(transitions(demos), steps=p["aux_steps"], batch_size=256, lr=1e-3, seed=seed)
    policy = _policy(demos, p["aux_steps"], seed)
    s0 = start_gen.sample(n_traj, seed=seed)[OBS].cpu()
    with torch.no_grad():
        trajs["CRIL"] = dyn.rollout(s0, policy, L)[OBS].cpu()
    timings["CRIL"] = time.perf_counter() - t0

    results = {"preset": preset, "seed": seed, "path_length": L, "noise_std": NOISE, "trajectories": n_traj,
               "methods": {}}
    for name in ("CRIL", "DGR", "t-DGR"):
        d = per_timestep_distance(trajs[name], path)
        results["methods"][name] = {"mean_distance": float(d.mean()), "coverage": coverage(trajs[name], path),
                                    "per_timestep_distance": [round(float(v), 4) for v in d],
                                    "train_seconds": round(timings[name], 1)}
    (out / "toy.json").write_text(json.dumps(results, indent=2))
    _plot(out / "toy.png", path, demos, trajs, results)
    return results


def _plot(file: Path, path: torch.Tensor, demos: TensorDict, trajs: dict, results: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    L = path.shape[0]
    fig, axes = plt.subplots(1, 5, figsize=(22, 4.0), gridspec_kw={"width_ratios": [1, 1, 1, 1, 1.1]})
    colours = plt.cm.viridis(torch.linspace(0, 1, L).numpy())
    ax = axes[0]
    some = demos[OBS].reshape(-1, L, 2)[:10]
    for tr in some:
        ax.scatter(tr[:, 0], tr[:, 1], c=colours, s=4, alpha=0.4)
    ax.plot(path[:, 0], path[:, 1], "k-", lw=1)
    ax.set_title("ground truth (+10 noisy demos)")
    for ax, name in zip(axes[1:], ("CRIL", "DGR", "t-DGR")):
        m = results["methods"][name]
        for tr in trajs[name][:5]:
            ax.plot(tr[:, 0], tr[:, 1], "-", color="0.7", lw=0.5)
            ax.scatter(tr[:, 0], tr[:, 1], c=colours, s=6)
        ax.plot(path[:, 0], path[:, 1], "k:", lw=0.8)
        ax.set_title(f"{name}: dist/step {m['mean_distance']:.2f}, coverage {m['coverage']:.2f}")
    for ax in axes[:4]:
        ax.set_xlim(-0.3, 2.3)
        ax.set_ylim(-0.2, 0.95)
    ax = axes[4]  # the per-timestep figure: how far generated point j is from path point j
    for name in ("CRIL", "DGR", "t-DGR"):
        ax.plot(range(L), results["methods"][name]["per_timestep_distance"], label=name)
    ax.axhline(NOISE, color="k", ls=":", lw=0.8, label="demo noise std")
    ax.set_xlabel("timestep j")
    ax.set_ylabel("mean |generated j - path j|")
    ax.set_title("per-timestep distance")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(file, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = CommandParser(
        prog="python -m lifelong.toy", description=help_text(__doc__),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="runs/toy",
                        help="output folder (toy.png, toy.json, and ckpt/PRESET-seedN/: a rerun with the same preset "
                             "and seed resumes or reuses its generator training)")
    parser.add_argument("--preset", default="small", choices=sorted(PRESETS), help="sizes (default: small)")
    parser.add_argument("--seed", type=int_at_least(0), default=0, help=f"seed, 0 to {SEED_MAX} (default 0)")
    parser.add_argument("--trajectories", type=int_at_least(1), default=20, help="generated trajectories per method")
    parser.add_argument("--threads", type=int_at_least(1), default=1, help="torch threads")
    args = parser.parse_args(argv)
    if args.seed > SEED_MAX:
        parser.error(f"--seed: expected an integer in [0, {SEED_MAX}], got {args.seed}")
    from configs import UsageError, make_dir, quiet_library_notices

    quiet_library_notices()
    try:
        make_dir(args.out, what="output folder")
    except UsageError as err:
        parser.error(f"--out: {err}")
    torch.set_num_threads(args.threads)
    res = run(Path(args.out), args.preset, args.seed, n_traj=args.trajectories, progress=sys.stderr.isatty())
    print(f"{'method':<8} {'mean dist to path point j':>26} {'coverage':>9} {'train s':>8}")
    for name, m in res["methods"].items():
        print(f"{name:<8} {m['mean_distance']:>26.3f} {m['coverage']:>9.2f} {m['train_seconds']:>8.1f}")
    print(f"wrote {Path(args.out) / 'toy.png'} and {Path(args.out) / 'toy.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
