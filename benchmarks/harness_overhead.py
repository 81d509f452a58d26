"""The experiments harness' own cost per run: Ray start, scheduling and the extra process, against starting the
same front-door commands directly, one after another, in one run of this script.

Both sides run the same ``--runs`` two-task ``smoke`` Finetune runs (seeds 1..N) with all CPUs each, so the harness
runs them one at a time too; a warm-up run fills the demonstration cache first. Reported: the wall time of each
side, their ratio, the harness' overhead per run in seconds and as a fraction of a direct run, and the time Ray
takes to start embedded (paid once per ``python -m experiments run``, whatever the number of runs).

Usage::

    python benchmarks/harness_overhead.py [--runs 2] [--repeats 1] [--out overhead.json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TABLE = """
table: overhead
chapter: lifelong
axes:
  strategy: [finetune]
  tasks: ["hammer,push-wall"]
metrics: [average_success]
seeds: {{smoke: [{seeds}]}}
set: ["trainer.progress_bar=false"]
"""


def _direct(root: Path, seeds: list[int], threads: int, env: dict[str, str]) -> float:
    start = time.perf_counter()
    for seed in seeds:
        subprocess.run([sys.executable, "-m", "lifelong.fit", "--strategy", "finetune", "--tasks", "hammer,push-wall",
                        "--preset", "smoke", "--seed", str(seed), "--set", "trainer.progress_bar=false",
                        "--run-dir", str(root / f"direct-{seed}"), "--accelerator", "cpu",
                        "--set", f"trainer.threads={threads}"],
                       cwd=REPO, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def _harness(root: Path, table: Path, threads: int, env: dict[str, str]) -> float:
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "experiments", "run", str(table), "--preset", "smoke", "--records", "none",
                    "--run-root", str(root), "--out", str(root / "report"), "--cpus-per-run", str(threads)],
                   cwd=REPO, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def _ray_start(env: dict[str, str]) -> float:
    code = ("import time; t = time.perf_counter(); from experiments.runner import init_ray; r = init_ray(None); "
            "r.cluster_resources(); print(time.perf_counter() - t); r.shutdown()")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, check=True, capture_output=True, text=True)
    return float(out.stdout.strip().splitlines()[-1])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=2, help="runs per side (seeds 1..N; default 2)")
    p.add_argument("--repeats", type=int, default=1, help="alternations direct/harness (default 1)")
    p.add_argument("--out", default=None, help="also write the numbers as JSON here")
    args = p.parse_args()
    threads = os.cpu_count() or 1
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        env = {**os.environ, "LONGHORIZON_CACHE": str(root / "cache"), "RAY_USAGE_STATS_ENABLED": "0",
               "MPLBACKEND": "Agg", "PYTHONPATH": str(REPO)}
        seeds = list(range(1, args.runs + 1))
        table = root / "overhead.yaml"
        table.write_text(TABLE.format(seeds=", ".join(map(str, seeds))))
        _direct(root / "warmup", [1], threads, env)  # demonstrations into the cache
        direct, harness = [], []
        for i in range(args.repeats):
            direct.append(_direct(root / f"d{i}", seeds, threads, env))
            harness.append(_harness(root / f"h{i}", table, threads, env))
        ray_start = _ray_start(env)
    d, h = sum(direct) / len(direct), sum(harness) / len(harness)
    per_run = (h - d) / args.runs
    result = {"runs": args.runs, "repeats": args.repeats, "threads": threads, "direct_seconds": direct,
              "harness_seconds": harness, "ratio_harness_to_direct": h / d, "overhead_seconds_per_run": per_run,
              "overhead_fraction_of_a_run": per_run / (d / args.runs), "ray_start_seconds": ray_start,
              "load_average_1min": os.getloadavg()[0]}
    print(f"direct {d:.1f} s, harness {h:.1f} s for {args.runs} smoke runs: ratio {h / d:.3f}; overhead "
          f"{per_run:.2f} s a run ({100 * per_run / (d / args.runs):.1f}% of a {d / args.runs:.1f} s smoke run); "
          f"Ray starts embedded in {ray_start:.2f} s; load average {os.getloadavg()[0]:.1f}")
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
