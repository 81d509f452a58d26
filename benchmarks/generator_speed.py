"""Generator speed: states per second of the batched sampler, and training steps per second of
``train_generator`` (its own Lightning Trainer, seeded batches, checkpoints) against a raw PyTorch loop on the
same network, loss, batch size and fused Adam. Ratios are measured in one run, so shared-machine load affects
both sides alike.

    python benchmarks/generator_speed.py [--backbone diffusion] [--unet-dim 64] [--unet-mults 1,2,2,2]
                                         [--batch-size 256] [--steps 300] [--states 16384] [--sample-steps 10]
                                         [--threads 1] [--json out.json]

The defaults are the ``small`` preset's generator (configs/lifelong/presets/small.yaml); the ``paper`` one is
``--unet-dim 128 --unet-mults 1,2,4,8 --batch-size 32 --sampler ancestral`` (the GeneratorConfig defaults; for the
GAN ``--gan-hidden 256,512,1024,1024,1024,1024 --gan-critic-hidden 512,256``). ``--backbone gan`` times WGAN-GP
generator steps (each after ``n_critic`` critic steps) against a raw loop of the same networks and losses.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import warnings

import torch
from tensordict import TensorDict

from configs.keys import OBS, TASK, TIMESTEP
from lifelong.generative import Generator, GeneratorConfig, train_generator
from lifelong.learner import make_adam


def synthetic(n: int, obs_dim: int, num_tasks: int, max_timestep: int) -> TensorDict:
    """Meta-World-shaped states (39-d, in [-0.3, 1]) with timesteps and task ids."""
    g = torch.Generator().manual_seed(0)
    return TensorDict({OBS: torch.rand(n, obs_dim, generator=g) * 1.3 - 0.3,
                       TIMESTEP: torch.randint(0, max_timestep, (n,), generator=g),
                       TASK: torch.randint(0, num_tasks, (n,), generator=g)}, batch_size=[n])


def make(cfg: GeneratorConfig, args) -> Generator:
    """The network both paths time, seeded, on ``--device``."""
    torch.manual_seed(0)
    gen = Generator(cfg, obs_dim=args.obs_dim, num_tasks=args.num_tasks, max_timestep=args.max_timestep)
    return gen.to(args.device)


def accelerator(args) -> str:
    """``train_generator``'s accelerator for ``--device`` (so both training paths run on the same device)."""
    return "cpu" if args.device == "cpu" else "gpu"


def steps_per_second(step, steps: int, warmup: int = 10) -> float:
    """Calls ``step()`` ``warmup`` times untimed, then ``steps`` times; returns the timed calls per second."""
    for _ in range(warmup):
        step()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    return steps / (time.perf_counter() - t0)


def raw_loop(cfg: GeneratorConfig, data: TensorDict, args) -> float:
    """The same network and diffusion loss in a plain loop (random batches, fused Adam); steps per second."""
    g = make(cfg, args)
    g.fit_normaliser(data[OBS])
    opt = make_adam(g.denoiser.parameters(), lr=cfg.lr, betas=cfg.betas, eps=cfg.eps, weight_decay=0.0)
    n = data.shape[0]

    def step():
        b = data[torch.randint(0, n, (cfg.batch_size,))]
        loss = g.loss(b)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    return steps_per_second(step, args.steps)


def raw_gan_loop(cfg: GeneratorConfig, data: TensorDict, args) -> float:
    """The same WGAN-GP networks and losses in a plain loop: ``n_critic`` critic steps (gradient penalty) on fresh
    sub-batches, then one generator step, each optimiser a fused Adam; generator steps per second."""
    from lifelong.generative.gan import gradient_penalty

    g = make(cfg, args)
    g.fit_normaliser(data[OBS])
    def adam(params):
        return make_adam(params, lr=cfg.gan_lr, betas=cfg.gan_betas, eps=cfg.eps, weight_decay=0.0)
    opt_g, opt_c = adam(g.gen.parameters()), adam(g.critic.parameters())
    n, b, dev = data.shape[0], cfg.batch_size, data.device

    def step():
        for _ in range(cfg.n_critic):
            batch = g.check_batch(data[torch.randint(0, n, (b,), device=dev)])
            real, (t, k) = g._x0(batch).flatten(1), g._cond(batch)
            with torch.no_grad():
                fake = g.gen(torch.randn(b, cfg.gan_noise_dim, device=dev), t, k)
            alpha = torch.rand(b, 1, device=dev)
            d_loss = (g.critic(fake, t, k).mean() - g.critic(real, t, k).mean()
                      + cfg.gp_weight * gradient_penalty(g.critic, real, fake, alpha, t, k))
            opt_c.zero_grad(set_to_none=True)
            d_loss.backward()
            opt_c.step()
        g_loss = -g.critic(g.gen(torch.randn(b, cfg.gan_noise_dim, device=dev), t, k), t, k).mean()
        opt_g.zero_grad(set_to_none=True)
        g_loss.backward()
        opt_g.step()

    return steps_per_second(step, args.steps)


def lightning_path(cfg: GeneratorConfig, data: TensorDict, args) -> float:
    g = make(cfg, args)
    with tempfile.TemporaryDirectory() as d:
        train_generator(g, data, steps=10, ckpt_dir=f"{d}/warm", seed=0, progress=False,  # warm-up, as raw
                        accelerator=accelerator(args))
        t0 = time.perf_counter()
        train_generator(g, data, steps=args.steps, ckpt_dir=f"{d}/run", seed=1, progress=False,
                        ckpt_every=args.ckpt_every, accelerator=accelerator(args))
        return args.steps / (time.perf_counter() - t0)


def sampling(cfg: GeneratorConfig, data: TensorDict, args) -> float:
    g = make(cfg, args)
    g.fit_normaliser(data[OBS])
    g.update_range(data[OBS])
    cond = data[: args.states].select(TIMESTEP, TASK)
    g.sample(condition=cond[: min(256, len(cond))], seed=0)
    t0 = time.perf_counter()
    g.sample(condition=cond, seed=0)
    return cond.shape[0] / (time.perf_counter() - t0)


def ints(text: str) -> tuple[int, ...]:
    """``"1,2,2,2"`` -> ``(1, 2, 2, 2)``."""
    return tuple(int(v) for v in text.split(","))


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--backbone", default="diffusion", choices=["diffusion", "gan"])
    p.add_argument("--unet-dim", type=int, default=64)
    p.add_argument("--unet-mults", default="1,2,2,2")
    p.add_argument("--gan-hidden", default="128,256,256,256,256,128", help="GAN generator widths (small preset)")
    p.add_argument("--gan-critic-hidden", default="256,128", help="GAN critic widths (small preset)")
    p.add_argument("--window", type=int, default=1)
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--steps", type=int, default=300, help="timed training steps per path")
    p.add_argument("--ckpt-every", type=int, default=1000)
    p.add_argument("--states", type=int, default=16384, help="states generated in the sampling measurement")
    p.add_argument("--sampler", default="ddim", choices=["ddim", "ancestral"])
    p.add_argument("--sample-steps", type=int, default=10)
    p.add_argument("--diffusion-steps", type=int, default=1000)
    p.add_argument("--sample-batch", type=int, default=4096)
    p.add_argument("--obs-dim", type=int, default=39)
    p.add_argument("--num-tasks", type=int, default=10)
    p.add_argument("--max-timestep", type=int, default=200)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--json", default=None, help="also write the results here")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    warnings.filterwarnings("ignore")
    cfg = GeneratorConfig(backbone=args.backbone, window=args.window, unet_dim=args.unet_dim,
                          unet_mults=ints(args.unet_mults), gan_hidden=ints(args.gan_hidden),
                          gan_critic_hidden=ints(args.gan_critic_hidden), batch_size=args.batch_size,
                          sampler=args.sampler, sample_steps=args.sample_steps, diffusion_steps=args.diffusion_steps,
                          sample_batch=args.sample_batch, log_every=10**9)
    data = synthetic(max(args.states, 20000), args.obs_dim, args.num_tasks, args.max_timestep)
    if args.device != "cpu":
        data = data.to(args.device)
    n_params = sum(p.numel() for p in make(cfg, args).parameters() if p.requires_grad)
    if args.backbone == "diffusion":  # only the sizes of the backbone measured
        sizes = {"unet_dim": args.unet_dim, "unet_mults": args.unet_mults, "sampler": args.sampler,
                 "sample_steps": args.sample_steps if args.sampler == "ddim" else args.diffusion_steps}
    else:
        sizes = {"gan_hidden": args.gan_hidden, "gan_critic_hidden": args.gan_critic_hidden}
    out = {"backbone": args.backbone, **sizes, "window": args.window, "trainable_parameters": n_params,
           "batch_size": args.batch_size, "threads": args.threads}
    out["states_per_s"] = sampling(cfg, data, args)
    out["train_steps_per_s_lightning"] = lightning_path(cfg, data.cpu(), args)
    raw = raw_loop if args.backbone == "diffusion" else raw_gan_loop
    out["train_steps_per_s_raw"] = raw(cfg, data, args)  # batches drawn on the device, as train_generator does
    out["lightning_over_raw"] = out["train_steps_per_s_lightning"] / out["train_steps_per_s_raw"]
    print(json.dumps(out, indent=2))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)
    return out


if __name__ == "__main__":
    main()
