"""What the `paper` t-DGR runs should take on one GPU: work counted from the code, per-step costs from assumptions.

Measured here (on the CPU, once each): the floating-point operations and the number of ATen operator calls (each
about one kernel launch on a GPU) of one step of each kind at the `paper` sizes:

- a learner step: the 4 x 512 MLP, batch 32, forward, MSE, backward, fused Adam;
- a generator training step: the 4-level U-net (widths 128-256-512-1024), batch 32, the diffusion loss, backward, Adam;
- a sampling call: one denoiser evaluation of a chunk of ``sample_batch`` (4096) states.

Counted from the configs and the demonstrations (`--states`, the real states per task of the cached 100
demonstrations of CW10's tasks, 79,794 in all): learner steps (an epoch is one pass over the current bucket at
3.2 real states per batch of 32 once replay fills 90% of it), generator steps (10^4 a bucket plus 5 x 10^4 on the
first), denoiser calls (900 replayed trajectories of up to L = 200 states a bucket, 1000 ancestral steps each, in
chunks of 4096) and evaluation env steps (100 episodes of at most 200 steps per task and row).

Each step's GPU time is taken as the larger of its launches (``--launch-us`` per operator call) and its FLOPs
(at ``--tflops``); env steps at ``--env-steps-per-s`` (the CPU workers beside the GPU). These are assumptions,
printed with the result; a GPU run of the first bucket is the check (``--set`` of the paper preset's counts).

Usage::

    python benchmarks/gpu_estimate.py [--launch-us 10] [--tflops 40] [--env-steps-per-s 8000] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import math

import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import FlopCounterMode

# Real states per task of the 100 cached demonstrations (seed 0, T 200) of CW10's tasks, in CW10's order.
CW10_STATES = {"hammer": 6648, "push-wall": 7889, "faucet-close": 6473, "push-back": 8706, "stick-pull": 11961,
               "handle-press-side": 4265, "push": 6102, "shelf-place": 8933, "window-close": 8017,
               "peg-unplug-side": 10800}


class OpCounter(TorchDispatchMode):
    """Counts ATen operator calls (about one GPU kernel launch each)."""

    def __init__(self) -> None:
        super().__init__()
        self.calls = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.calls += 1
        return func(*args, **(kwargs or {}))


def measure(step) -> tuple[int, int]:
    """(FLOPs, operator calls) of one call of ``step`` (after one warm-up call)."""
    step()
    counter = OpCounter()
    with counter:
        step()
    with FlopCounterMode(display=False) as flops:
        step()
    return int(flops.get_total_flops()), counter.calls


def steps() -> dict[str, tuple[int, int]]:
    from tensordict import TensorDict

    from configs.keys import OBS, TASK, TIMESTEP
    from lifelong.generative import Generator, GeneratorConfig
    from lifelong.learner import Learner, make_adam

    torch.manual_seed(0)
    learner = Learner(obs_dim=39, action_dim=4, num_tasks=20, hidden=512, layers=4, lr=1e-4)
    opt = make_adam(learner.parameters(), lr=1e-4, betas=(0.9, 0.999), eps=1e-8, weight_decay=0.0)
    obs, task, action = torch.randn(32, 39), torch.randint(0, 20, (32,)), torch.rand(32, 4) * 2 - 1

    def learner_step():
        loss = torch.nn.functional.mse_loss(learner(obs, task), action)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    cfg = GeneratorConfig()
    gen = Generator(cfg, obs_dim=39, num_tasks=20, max_timestep=200)
    data = TensorDict({OBS: torch.randn(256, 39), TIMESTEP: torch.randint(0, 200, (256,)),
                       TASK: torch.randint(0, 20, (256,))}, batch_size=[256])
    gen.fit_normaliser(data[OBS], data[TASK])
    gopt = make_adam(gen.denoiser.parameters(), lr=cfg.lr, betas=cfg.betas, eps=cfg.eps, weight_decay=0.0)

    def generator_step():
        loss = gen.loss(data[: cfg.batch_size])
        gopt.zero_grad(set_to_none=True)
        loss.backward()
        gopt.step()

    x = torch.randn(cfg.sample_batch, 1, 39)
    s = torch.randint(0, cfg.diffusion_steps, (cfg.sample_batch,))
    t = torch.randint(0, 200, (cfg.sample_batch,))
    k = torch.randint(0, 20, (cfg.sample_batch,))

    @torch.no_grad()
    def denoiser_call():
        gen.denoiser(x, s, t, k)

    return {"learner step": measure(learner_step), "generator step": measure(generator_step),
            "denoiser call (4096 states)": measure(denoiser_call)}


def counts(benchmark: str) -> dict[str, float]:
    """Steps of each kind in a `paper` t-DGR run of ``benchmark`` (cw10 or cw20: CW10 twice)."""
    per_task = list(CW10_STATES.values()) * (2 if benchmark == "cw20" else 1)
    epochs, batch, r = 300, 32, 0.9
    learner = epochs * (math.ceil(per_task[0] / batch)
                        + sum(math.ceil(n / (batch * (1 - r))) for n in per_task[1:]))
    buckets = len(per_task)
    generator = 10_000 * buckets + 50_000
    replayed = 900 * 200  # n = r|D|/(1-r) = 900 trajectories of up to L = 200 states
    denoiser = (buckets - 1) * math.ceil(replayed / 4096) * 1000
    env = (buckets + 1) * buckets * 100 * 200  # every task, before the first bucket and after each
    return {"learner step": learner, "generator step": generator, "denoiser call (4096 states)": denoiser,
            "env step": env}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--launch-us", type=float, default=10.0, help="GPU time per operator call, microseconds")
    p.add_argument("--tflops", type=float, default=40.0, help="sustained float32 TFLOP/s where a step is compute-bound")
    p.add_argument("--env-steps-per-s", type=float, default=8000.0, help="evaluation env steps a second (CPU workers)")
    p.add_argument("--json", default=None)
    args = p.parse_args()
    measured = steps()
    print(f"assumptions: {args.launch_us:g} us per operator call, {args.tflops:g} TFLOP/s, "
          f"{args.env_steps_per_s:g} env steps/s")
    print(f"{'step':30s} {'GFLOP':>9s} {'op calls':>9s} {'GPU ms':>8s}")
    per_step = {}
    for name, (flops, calls) in measured.items():
        ms = 1e3 * max(calls * args.launch_us * 1e-6, flops / (args.tflops * 1e12))
        per_step[name] = ms
        print(f"{name:30s} {flops / 1e9:9.3f} {calls:9d} {ms:8.2f}")
    per_step["env step"] = 1e3 / args.env_steps_per_s
    out = {"assumptions": vars(args), "measured": {k: {"flops": f, "op_calls": c} for k, (f, c) in measured.items()},
           "runs": {}}
    for bench in ("cw10", "cw20"):
        c = counts(bench)
        hours = {k: c[k] * per_step[k] / 3.6e6 for k in c}
        out["runs"][bench] = {"counts": c, "hours": hours, "total_hours": sum(hours.values())}
        print(f"\npaper t-DGR {bench}: {sum(hours.values()):.1f} h")
        for k in c:
            print(f"  {k:30s} {c[k]:12,.0f} x {per_step[k]:7.3f} ms = {hours[k]:6.2f} h")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
