"""Does a bounded cache still hold the observation a step recalls, at the step that recalls it?

A memory dependency pair ``(p, q)`` says that the action at step ``q`` needs observation ``o_p``. With a bounded
cache (:class:`memory.cache.CacheBudget`) ``o_p`` can only be recalled at ``q`` if it is still cached then. This
probe steps a finished run's policy through fresh expert demonstrations of its task (teacher forcing: the expert's
actions are fed back, so every cache sees the same history) and reports, per cache budget:

- ``kept``: the fraction of pairs with ``p < q`` whose ``o_p`` is in the cache at step ``q``;
- ``recall_acc``: how often the policy's most likely action at the recall steps ``q`` is the expert's.

and, from the tuned head's attention on the same episodes with the full cache (the run's ``tuner`` head, layer 1
head 1 by default, the head the attention policy scores with):

- ``age``: steps from ``p`` to ``q`` (median and quartiles), against the recent window of each budget;
- ``attention_at_need``: the head's attention from ``o_q`` to ``o_p``;
- ``attention_at_exit``: for a ``W``-token recent window, the largest attention a token has received by the time
  ``W`` newer tokens have arrived (what the default score, ``max``, ranks it by when it leaves the window), for the
  recalled observations ``o_p`` and for every other token, and the fraction of ``o_p`` ranked above the median
  other token.

If the recalled observations are needed long after they leave the window and get no more attention than other
tokens before that, a score of attention received so far cannot tell them apart in time.

Usage::

    python benchmarks/cache_recall_probe.py RUN_DIR [RUN_DIR ...] [--episodes 100] [--tokens 8,16,32] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

from configs import RunFolder, UsageError
from configs.keys import ACTION, LENGTH, OBS, PAIRS
from memory.attention import AttentionCapture
from memory.cache import POLICIES, SCORES, CacheBudget
from memory.config import resume_config
from memory.evaluate import budget_of, load_policy, name_list, token_budgets
from memory.run import with_recall_queries


def demonstrations(cfg, episodes: int, seed: int):
    """``episodes`` fresh annotated expert episodes of the run's task and settings (another dataset seed)."""
    from memory.data.generation import generate_dataset

    ds = generate_dataset(cfg.task, n=episodes, seed=seed, env_kwargs=cfg.data.env_kwargs, workers=1,
                          cache_dir=cfg.data.cache_dir, progress=False)
    return ds.collate(range(len(ds)))


def recall_pairs(batch) -> torch.Tensor:
    """``[N, 3]`` rows ``(episode, p, q)`` of every pair with ``p < q``."""
    pairs = batch[PAIRS]
    b = torch.arange(pairs.shape[0])[:, None].expand(pairs.shape[:2])
    real = (pairs[..., 0] >= 0) & (pairs[..., 0] < pairs[..., 1])
    return torch.stack([b[real], pairs[..., 0][real], pairs[..., 1][real]], dim=1)


@torch.inference_mode()
def step_through(model, batch, budget: CacheBudget | None, rows: torch.Tensor) -> dict[str, float]:
    """Teacher-forced incremental decoding of the batch with ``budget``: ``kept`` and ``recall_acc``."""
    obs, actions = batch[OBS], batch[ACTION]
    B, T = actions.shape
    cache = model.init_cache(B, max_steps=T, budget=budget)
    kept = torch.zeros(len(rows), dtype=torch.bool)
    right = torch.zeros(len(rows), dtype=torch.bool)
    for t in range(T):
        logits = model.step(obs[:, t], cache, None if t == 0 else actions[:, t - 1])
        now = (rows[:, 2] == t).nonzero().squeeze(1)
        if not len(now):
            continue
        b, p = rows[now, 0], rows[now, 1]
        if cache.positions is None:  # the full cache holds every token
            kept[now] = True
        else:
            kept[now] = (cache.positions[b] == 2 * p[:, None]).any(dim=1)
        right[now] = logits[b].argmax(dim=1) == actions[b, t]
    return {"kept": kept.float().mean().item(), "recall_acc": right.float().mean().item()}


@torch.inference_mode()
def head_attention(model, batch, head: tuple[int, int]) -> torch.Tensor:
    """``[B, 2T, 2T]`` the scoring head's attention with the full cache."""
    with AttentionCapture(model, [head]) as capture:
        model(batch[OBS], batch[ACTION], batch[LENGTH])
    return capture.maps[head].float()


def exit_scores(A: torch.Tensor, lengths: torch.Tensor, window: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``[B, 2T]`` each token's largest attention received from the queries up to ``window`` tokens after it, and a
    mask of the tokens that do leave such a window inside their episode."""
    B, L, _ = A.shape
    i = torch.arange(L)[:, None]
    j = torch.arange(L)[None, :]
    inside = (i >= j) & (i <= j + window)
    score = (A * inside).amax(dim=1)
    leaves = j.expand(B, L) + window < (2 * lengths)[:, None]
    return score, leaves


def quartiles(x: torch.Tensor) -> list[float]:
    return [round(float(v), 1) for v in torch.quantile(x.float(), torch.tensor([0.25, 0.5, 0.75]))]


def probe(run: Path, *, episodes: int, seed: int, tokens: list[int], policies: list[str], window: int | None = None,
          score: str = "max") -> dict:
    folder = RunFolder.existing(run, action="probe").check_chapter("memory")
    metrics = json.loads(folder.metrics_path.read_text())
    cfg = resume_config(folder.load_config())
    model = load_policy(folder, metrics)
    batch = demonstrations(cfg, episodes, seed)
    rows = recall_pairs(batch)
    if not len(rows):
        raise SystemExit(f"cache_recall_probe: error: {run}: the demonstrations have no pair with p < q")
    lengths = batch[LENGTH]
    budgets = [budget_of(cfg, k, pol, score, window=window) for pol in policies for k in tokens]
    head = (cfg.tuner.layers[0] if cfg.tuner.layers else 0, cfg.tuner.head)  # the tuned head, as the budgets' own
    A = head_attention(model, batch, head)
    b, p, q = rows.unbind(1)
    age = (q - p).float()
    recalled_per_episode = torch.tensor([len(set(p[b == e].tolist())) for e in range(len(lengths))]).float()
    out = {"run": run.name, "task": cfg.task, "method": cfg.method, "seed": cfg.seed, "episodes": episodes,
           "pairs": len(rows), "mean_length": float(lengths.float().mean()),
           "age_steps_quartiles": quartiles(age),
           "recalled_observations_per_episode": float(recalled_per_episode.mean()),
           "attention_at_need": float(A[b, 2 * q, 2 * p].mean()),
           "budgets": []}
    recalled = torch.zeros(A.shape[:2], dtype=torch.bool)
    recalled[b, 2 * p] = True
    budgets = with_recall_queries(budgets, model, cfg)
    for budget in [None] + budgets:
        started = time.perf_counter()
        row = {"tokens": budget.tokens if budget else None, "policy": budget.policy if budget else "full",
               "window": budget.window if budget else None,
               "score": budget.score if budget and budget.policy == "attention" else None,
               **step_through(model, batch, budget, rows)}
        if budget is not None and budget.policy == "attention":
            score, leaves = exit_scores(A, lengths, budget.window)
            mem, other = score[recalled & leaves], score[~recalled & leaves]
            row.update({"needed_after_window": float((age * 2 > budget.window).float().mean()),
                        "attention_at_exit_recalled": float(mem.mean()) if len(mem) else None,
                        "attention_at_exit_other": float(other.mean()) if len(other) else None,
                        "recalled_above_other_median": (float((mem > other.median()).float().mean())
                                                        if len(mem) and len(other) else None)})
        row["seconds"] = round(time.perf_counter() - started, 1)
        out["budgets"].append(row)
        label = "full cache" if budget is None else budget.label + (
            f" ({budget.score})" if budget.policy == "attention" else "")
        print(f"cache_recall_probe: {run.name}: {label:>20} kept "
              f"{row['kept']:.3f}, recall-step accuracy {row['recall_acc']:.3f}", file=sys.stderr)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", type=Path, help="finished memory.fit run folders (with their checkpoints)")
    p.add_argument("--episodes", type=int, default=100, help="fresh expert episodes per run")
    p.add_argument("--seed", type=int, default=7, help="dataset seed of the fresh episodes (the runs train on 0)")
    p.add_argument("--tokens", type=token_budgets, default=[8, 16, 32],
                   help="cache budgets K (tokens; default 8,16,32)")
    p.add_argument("--policies", type=name_list("--policies", POLICIES, "a policy"), default=["attention", "recency"],
                   help="eviction policies (default attention,recency)")
    p.add_argument("--window", type=int, default=None, help="recent tokens always kept (default K // 2)")
    p.add_argument("--score", choices=SCORES, default="max", help="the attention policy's token score")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    try:
        results = [probe(run, episodes=args.episodes, seed=args.seed, tokens=args.tokens, policies=args.policies,
                         window=args.window, score=args.score)
                   for run in args.runs]
    except (UsageError, ValueError, OSError) as err:
        print(f"cache_recall_probe: error: {err}", file=sys.stderr)
        return 2
    text = json.dumps(results, indent=1)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
