"""Evaluate a finished memory run again, under bounded key-value caches: success rate against the cache budget.

The trained weights a run evaluated (``checkpoints/last.ckpt``, or ``best.ckpt`` with ``train.select: val-loss``)
are rolled out on the run's own evaluation seeds once per budget of ``--tokens`` and policy of ``--policies``
(:mod:`memory.cache`), and once with the full cache. Rows are written to ``RUN_DIR/cache_budget.json`` as they
finish, so a killed evaluation continues where it stopped; ``--force`` recomputes them.

Examples:
    python -m memory.evaluate runs/hallway-attention-tuner-small-1 --tokens 8,16,32 --policies attention,recency
    python -m memory.evaluate runs/hallway-vanilla-small-1 --tokens 8,16 --heads all --trials 200
    python -m memory.evaluate runs/mortar-mayhem-attention-tuner-small-1 --tokens 32,64 --policies attention --score key

--score key scores each token by its key against the tuned head's recall query, taken from the run's own training
demonstrations (generated again where they are not cached).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from configs.cli import CommandParser, help_text
from configs.errors import UsageError, int_at_least
from configs.integrity import DamagedFileError, read_torch
from configs.run import RunFolder, hold_folder, release_folders, write_json_atomic

RESULTS = "cache_budget.json"


def token_budgets(text: str) -> list[int]:
    """An argparse type: comma-separated cache budgets K (integers >= 2), each once."""
    out = []
    for part in text.split(","):
        try:
            value = int(part)
        except ValueError:
            raise argparse.ArgumentTypeError(f"--tokens takes comma-separated integers >= 2, got {part!r}") from None
        if value < 2:
            raise argparse.ArgumentTypeError(f"--tokens takes integers >= 2 (a step appends two tokens), got {value}")
        if value in out:
            raise argparse.ArgumentTypeError(f"--tokens names {value} twice in {text!r}; give each budget once")
        out.append(value)
    return out


def name_list(flag: str, accepted: Sequence[str], noun: str, note: str = ""):
    """An argparse type: comma-separated names out of ``accepted``, each once."""

    def parse(text: str) -> list[str]:
        out = [p.strip() for p in text.split(",")]
        for p in out:
            if p not in accepted:
                raise argparse.ArgumentTypeError(f"{flag} takes {', '.join(accepted)}{note}, got {p!r}")
        if len(set(out)) < len(out):
            raise argparse.ArgumentTypeError(f"{flag} names {noun} twice in {text!r}; give each once")
        return out

    return parse


POLICY_CHOICES = ("recency", "attention")  # memory.cache.POLICIES, without importing torch for --help
SCORE_CHOICES = ("max", "sum", "relative", "key")  # memory.cache.SCORES, likewise


def parser() -> argparse.ArgumentParser:
    doc = help_text(__doc__)
    p = CommandParser(prog="python -m memory.evaluate", description=doc.split("\n\n")[0],
                      epilog=doc.split("\n\n", 1)[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", help="a finished memory.fit run folder (with metrics.json)")
    p.add_argument("--tokens", type=token_budgets, default=[8, 16, 32], help="cache budgets K (default 8,16,32)")
    p.add_argument("--policies", type=name_list("--policies", POLICY_CHOICES, "a policy"),
                   default=["attention", "recency"], help="eviction policies (default attention,recency)")
    p.add_argument("--heads", choices=("tuned", "all"), default=None,
                   help="scoring heads of the attention policy (default the run's eval.cache_heads: tuned)")
    p.add_argument("--window", type=int_at_least(0), default=None, help="recent tokens always kept (default K // 2)")
    p.add_argument("--score", type=name_list("--score", SCORE_CHOICES, "a score", " (comma-separated)"), default=None,
                   help="the attention policy's token scores, comma-separated: max, sum, relative, key (default the "
                        "run's eval.cache_score: max); the recency policy has none")
    p.add_argument("--trials", type=int_at_least(1), default=None,
                   help="evaluation trials (default the run's eval.trials)")
    p.add_argument("--workers", type=int_at_least(0), default=None,
                   help="rollout processes (default every core; 0: in process)")
    p.add_argument("--force", action="store_true",
                   help="evaluate the rows asked for again, even where cache_budget.json has them (its other rows "
                        "stay; a damaged file is started over)")
    return p


def load_policy(folder: RunFolder, metrics: dict[str, Any]):
    """The model and weights the run evaluated."""
    from memory.module import build_policy

    selected = metrics.get("selected", {}).get("by", "last")
    path = folder.checkpoints / ("best.ckpt" if selected == "val-loss" else "last.ckpt")
    if not path.is_file():
        raise UsageError(f"{path} is missing: the run's evaluated weights are needed (records keep no checkpoints)")
    state = read_torch(path)["state_dict"]
    model = build_policy(metrics["settings"]["model"])
    model.load_state_dict({k.removeprefix("model."): v for k, v in state.items() if k.startswith("model.")})
    return model.eval()


ROW_KEYS = ("tokens", "policy", "window", "heads", "score", "trials", "success_rate")


def budget_of(cfg, tokens: int, policy: str, score: str | None = None, *, heads: str | None = None,
              window: int | None = None):
    """A run's budget of ``tokens`` and ``policy``: its ``eval.cache_*`` with ``score``, ``heads`` and ``window``
    where given (recency: the defaults, which it does not read), or a UsageError naming the setting no budget of
    ``tokens`` can have."""
    import copy

    from memory.config import cache_budget

    c = copy.deepcopy(cfg)
    if policy == "attention":
        c.eval.cache_heads = heads or c.eval.cache_heads
        c.eval.cache_window = window if window is not None else c.eval.cache_window
        c.eval.cache_score = score or c.eval.cache_score
    else:
        c.eval.cache_heads, c.eval.cache_window, c.eval.cache_score = "tuned", None, "max"
    try:
        return cache_budget(c, tokens=tokens, policy=policy)
    except ValueError as err:  # a window, heads or score no budget of these tokens can have
        field = getattr(err, "field", None)
        if field == "window":
            raise UsageError(f"--window {window} with --tokens {tokens}: {err}") from None
        if field == "score":
            raise UsageError(f"--score {score}: {err}") from None
        raise UsageError(f"--tokens {tokens} ({policy}): {err}") from None


def _row_key(budget, trials: int) -> dict[str, Any]:
    """What identifies a budget's row in ``cache_budget.json``."""
    return {"tokens": budget.tokens if budget else None, "policy": budget.policy if budget else "full",
            "window": budget.window if budget else None,
            "heads": ((budget.heads if budget.heads == "all" else [list(h) for h in budget.heads])
                      if budget else None),
            "score": budget.score if budget else None, "trials": trials}


def _matches(row: dict[str, Any], key: dict[str, Any]) -> bool:
    """Whether a ``cache_budget.json`` row is the one of ``key`` (:func:`_row_key`)."""
    return all(row.get(k) == v for k, v in key.items())


def _read_json(path: Path, what: str, *keys: str) -> dict[str, Any]:
    """A JSON object file holding ``keys``, or a UsageError naming the file and what is wrong with it."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise UsageError(f"{path}: not readable as {what} ({err})") from None
    missing = [k for k in keys if not isinstance(data, dict) or k not in data]
    if missing:
        raise UsageError(f"{path}: not {what} (it has no {missing[0]!r})")
    return data


def _rows(path: Path) -> list[dict[str, Any]]:
    """The rows already in ``cache_budget.json``; a damaged file is refused, naming it (``--force`` starts over)."""
    hint = "; --force evaluates every row again and rewrites it"
    try:
        rows = _read_json(path, "memory.evaluate's results", "rows")["rows"]
    except UsageError as err:
        raise UsageError(f"{err}{hint}") from None
    if not isinstance(rows, list) or not all(isinstance(r, dict) and all(k in r for k in ROW_KEYS) for r in rows):
        raise UsageError(f"{path}: a row lacks one of {', '.join(ROW_KEYS)}{hint}")
    return rows


def main(argv: list[str] | None = None) -> int:
    from configs.kernel import run_command

    args = parser().parse_args(argv)
    try:
        return run_command("memory.evaluate", lambda: _evaluate(args),
                           interrupted="interrupted; the rows finished are in cache_budget.json, and the same "
                                       "command continues from them")
    finally:
        release_folders()


def _evaluate(args: argparse.Namespace) -> int:
    try:
        from memory.config import resume_config
        from memory.rollout import eval_seeds, evaluate

        folder = RunFolder.existing(args.run_dir, action="evaluate").check_chapter("memory")
        hold_folder(folder.path)  # two evaluations at once would each write cache_budget.json without the other's rows
        if not folder.metrics_path.is_file():
            raise UsageError(f"{folder.path} has no metrics.json: the run has not finished")
        metrics = _read_json(folder.metrics_path, "a memory.fit metrics file", "settings")
        if not isinstance(metrics["settings"], dict) or "model" not in metrics["settings"]:
            raise UsageError(f"{folder.metrics_path}: not a memory.fit metrics file (its settings hold no model)")
        cfg = resume_config(folder.load_config())
        trials = cfg.eval.trials if args.trials is None else args.trials
        scores = args.score or [cfg.eval.cache_score]
        budgets: list = [None]
        for policy in args.policies:
            # the recency policy keeps the newest tokens whatever the score, heads or window: one budget, the default
            for score in (scores if policy == "attention" else [None]):
                for k in args.tokens:
                    budgets.append(budget_of(cfg, k, policy, score, heads=args.heads, window=args.window))
        budgets = list(dict.fromkeys(budgets))
        out = folder.path / RESULTS
        rows: list[dict[str, Any]] = []
        if out.is_file():
            try:
                rows = _rows(out)
            except UsageError:
                if not args.force:
                    raise
                # damaged: --force starts it over
        keys = [_row_key(b, trials) for b in budgets]
        if args.force:  # the rows asked for are evaluated again; the file's other rows stay
            rows = [r for r in rows if not any(_matches(r, key) for key in keys)]
        model = load_policy(folder, metrics)
        todo = [b for b, key in zip(budgets, keys) if not any(_matches(r, key) for r in rows)]
        from memory.run import with_recall_queries

        # the recall queries of a key score, from the run's training demonstrations, only where a row needs them
        scored = dict(zip(todo, with_recall_queries(todo, model, cfg)))
        budgets = [scored.get(b, b) for b in budgets]
    except (DamagedFileError, ValueError) as err:
        raise UsageError(str(err)) from None
    seeds = eval_seeds(cfg.seed, trials)
    asked = []
    for budget, key in zip(budgets, keys):
        done = [r for r in rows if _matches(r, key)]
        if done:
            asked.append(done[-1])
            continue
        started = time.time()
        result = evaluate(metrics["settings"]["model"], model.state_dict(), task=cfg.task,
                          env_kwargs=cfg.data.env_kwargs, seeds=seeds, workers=args.workers, wave=cfg.eval.wave,
                          model=model, budget=budget, progress=True if sys.stderr.isatty() else "lines",
                          label=budget.label if budget else "full cache")
        rows.append({**key, "success_rate": result["success_rate"], "mean_steps": result["mean_steps"],
                     "seconds": time.time() - started})
        asked.append(rows[-1])
        write_json_atomic(out, {"task": cfg.task, "method": cfg.method, "seed": cfg.seed, "rows": rows})
        print(f"memory.evaluate: {budget.label if budget else 'full cache':>14}: success {result['success_rate']:.3f} "
              f"over {trials} trials", file=sys.stderr)
    # the rows asked for, in the order asked (the file keeps every row measured so far)
    print(json.dumps({"task": cfg.task, "method": cfg.method, "seed": cfg.seed, "rows": asked}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
