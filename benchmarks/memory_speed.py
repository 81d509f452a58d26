"""Speed of the memory Transformer: training tokens/s against a raw PyTorch loop, rollout steps/s with the KV cache.

Training compares one optimiser step (forward, loss, backward, Adam) of

- ``raw``: the same architecture written the plain way, ``nn.TransformerEncoder`` (post-norm, causal mask) over the
  interleaved tokens, the embedder run on every padded step, a hand-written loop;
- ``ours``: :class:`memory.model.MemoryTransformer` with the imitation loss (the vanilla Transformer);
- ``ours+tuner``: the same with :class:`memory.attention.AttentionCapture` on head (0, 0) and the AttentionTuner loss.

Batches are Minigrid-like trajectories, either all full length (both do the same work) or with lengths uniform in
``[T/4, T]`` padded to ``T`` (ours embeds the real steps only). Tokens/s counts real tokens (2 per real step).

Rollout compares ``step()`` with the cache against re-running ``forward()`` on the whole history at every step, for a
batch of episodes stepped together (model only, no simulator), both under ``torch.inference_mode`` as rollouts run.

On a shared machine give it one thread (``--threads 1``): a two-thread OpenMP pool beside other jobs makes every
small operation wait for a descheduled thread, which hits the cached step (many small operations) far harder than
recomputation and so says more about the neighbours than about the cache.

Usage::

    python benchmarks/memory_speed.py                                  # small size, torch's threads
    python benchmarks/memory_speed.py --size paper --parts rollout --threads 1   # the thesis' size, rollouts only
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch
from torch import nn

from memory.attention import AttentionCapture
from memory.embedders import ActionEmbedder, MinigridEmbedder
from memory.loss import AttentionTunerConfig, imitation_loss
from memory.model import build_model, sinusoidal_encoding

SIZES = {
    "small": dict(d_model=128, n_layers=2, n_heads=2, d_ff=512),
    "paper": dict(d_model=512, n_layers=4, n_heads=2, d_ff=2048),
}
NUM_ACTIONS = 4


class RawTransformer(nn.Module):
    """The thesis' model written the plain way: embed every step, ``nn.TransformerEncoder`` with a causal mask."""

    def __init__(self, *, d_model, n_layers, n_heads, d_ff, dropout=0.1, max_steps=1024):
        super().__init__()
        self.obs_embedder = MinigridEmbedder(d_model)
        self.action_embedder = ActionEmbedder(NUM_ACTIONS, d_model)
        self.register_buffer("pe", sinusoidal_encoding(max_steps, d_model))
        self.norm = nn.LayerNorm(d_model)
        self.dropout = nn.Dropout(dropout)
        layer = nn.TransformerEncoderLayer(d_model, n_heads, d_ff, dropout, batch_first=True, norm_first=False)
        self.encoder = nn.TransformerEncoder(layer, n_layers, enable_nested_tensor=False)
        self.output = nn.Linear(d_model, NUM_ACTIONS)

    def forward(self, obs, actions):
        B, T = actions.shape
        o = self.obs_embedder(obs.flatten(0, 1)).view(B, T, -1) + self.pe[:T]
        a = self.action_embedder(actions) + self.pe[:T]
        x = self.dropout(self.norm(torch.stack([o, a], 2).flatten(1, 2)))
        mask = nn.Transformer.generate_square_subsequent_mask(2 * T)
        return self.output(self.encoder(x, mask=mask, is_causal=True)[:, 0::2])


def make_batch(B, T, padded, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.stack(
        [torch.randint(0, n, (B, T, 7, 7), generator=g) for n in (11, 6, 3)], dim=-1
    ).to(torch.uint8)
    actions = torch.randint(0, NUM_ACTIONS, (B, T), generator=g)
    lengths = torch.randint(max(1, T // 4), T + 1, (B,), generator=g) if padded else torch.full((B,), T)
    lengths[0] = T
    pairs = [torch.tensor([[0, int(n) - 1]]) for n in lengths]
    return obs, actions, lengths, pairs


def time_interleaved(fns: dict, iters: int, warmup: int = 1) -> dict:
    """Median seconds per call of each function, calling them round-robin so that load changes hit all alike."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    times = {k: [] for k in fns}
    for _ in range(iters):
        for k, fn in fns.items():
            start = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - start)
    return {k: statistics.median(v) for k, v in times.items()}


def training_steps(size, batch):
    """One optimiser-step closure per variant (raw, ours, ours+tuner), each with its own model and Adam."""
    obs, actions, lengths, pairs = batch
    fns = {}
    torch.manual_seed(0)
    raw = RawTransformer(**SIZES[size])
    raw_opt = torch.optim.Adam(raw.parameters(), lr=1e-4, fused=True)

    def raw_step():
        loss = imitation_loss(raw(obs, actions), actions, lengths)
        raw_opt.zero_grad(set_to_none=True)
        loss.backward()
        raw_opt.step()

    fns["raw"] = raw_step
    for name, cfg in [("ours", None), ("ours+tuner", AttentionTunerConfig())]:
        torch.manual_seed(0)
        model = build_model("minigrid", num_actions=NUM_ACTIONS, **SIZES[size])
        opt = torch.optim.Adam(model.parameters(), lr=1e-4, fused=True)

        def step(model=model, opt=opt, cfg=cfg):
            if cfg is None:
                loss = imitation_loss(model(obs, actions, lengths), actions, lengths)
            else:
                heads = cfg.capture_heads(n_layers=model.n_layers, n_heads=model.n_heads)
                with AttentionCapture(model, heads=heads) as cap:
                    logits = model(obs, actions, lengths)
                memory = cfg.loss(cap.maps, pairs, lengths, n_heads=model.n_heads)
                loss = imitation_loss(logits, actions, lengths) + memory
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

        fns[name] = step
    return fns


def bench_training(size, B, T, iters, padded):
    batch = make_batch(B, T, padded)
    tokens = 2 * int(batch[2].sum())
    seconds = time_interleaved(training_steps(size, batch), iters)
    return {k: tokens / v for k, v in seconds.items()}


@torch.inference_mode()
def bench_rollout(size, B, T, iters):
    torch.manual_seed(0)
    model = build_model("minigrid", num_actions=NUM_ACTIONS, **SIZES[size]).eval()
    obs, _, _, _ = make_batch(B, T, padded=False)

    def cached():
        cache = model.init_cache(B, max_steps=T)
        action = None
        for t in range(T):
            action = model.step(obs[:, t], cache, prev_action=action).argmax(-1)

    def recompute():
        actions = torch.zeros(B, T, dtype=torch.long)
        for t in range(T):
            logits = model(obs[:, : t + 1], actions[:, : t + 1], torch.full((B,), t + 1))
            actions[:, t] = logits[:, t].argmax(-1)

    seconds = time_interleaved({"cache": cached, "recompute": recompute}, iters)
    return {k: B * T / v for k, v in seconds.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", choices=sorted(SIZES), default="small")
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--steps", type=int, default=64, help="timesteps per trajectory (2x tokens)")
    parser.add_argument("--iters", type=int, default=5, help="timed optimiser steps per variant (median)")
    parser.add_argument("--rollout-batch", type=int, default=16)
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--parts", choices=("all", "training", "rollout"), default="all")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"size={args.size} {SIZES[args.size]} batch={args.batch} T={args.steps} threads={args.threads} "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")

    for padded in (False, True) if args.parts != "rollout" else ():
        r = bench_training(args.size, args.batch, args.steps, args.iters, padded)
        label = "padded lengths U[T/4,T]" if padded else "full-length batch"
        print(f"training, {label}: real tokens/s")
        for k, v in r.items():
            print(f"  {k:11s} {v:10.0f}   ratio to raw {v / r['raw']:.2f}")

    if args.parts == "training":
        return
    r = bench_rollout(args.size, args.rollout_batch, args.steps, max(1, args.iters // 2))
    print(f"rollout, {args.rollout_batch} episodes x {args.steps} steps: steps/s")
    print(f"  cache       {r['cache']:10.0f}")
    print(f"  recompute   {r['recompute']:10.0f}")
    print(f"  ratio cache/recompute {r['cache'] / r['recompute']:.2f}")


if __name__ == "__main__":
    main()
