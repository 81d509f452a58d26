"""The experiments harness' own cost: per run (scheduling, the Ray task around the front door) and per command
(Ray start, the report, shut-down), against starting the same front-door commands directly, in one run of this script.

Both sides run the same ``--runs`` two-task ``smoke`` Finetune runs (seeds 1..N) with all CPUs each, so the harness
runs them one at a time too; a warm-up run fills the demonstration cache first. The harness' time is split with the
start and end times each run's ``harness.json`` records around its front door: the **start-up** (from the command
to the first front door: Python, Ray's embedded start, the first worker), the **gaps** between one run's end and
the next one's start (what the harness adds per run), the runs themselves, and the **wind-up** (the last run's end
to the command's exit: the report's tables and plots, Ray's shut-down). Reported: each part, the per-run overhead
(the mean gap) as a fraction of a direct run, the per-command cost (start-up and wind-up), and the ratio of the
two sides' wall times. The mean difference between a front door's own time under the harness and alone is printed
too: it is the same command either way, so on a shared machine that difference is the neighbours' load.

Usage::

    python benchmarks/harness_overhead.py [--runs 3] [--repeats 1] [--out overhead.json]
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


def _direct(root: Path, seeds: list[int], threads: int, env: dict[str, str]) -> list[float]:
    """Wall seconds of each run started directly."""
    times = []
    for seed in seeds:
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "lifelong.fit", "--strategy", "finetune", "--tasks", "hammer,push-wall",
                        "--preset", "smoke", "--seed", str(seed), "--set", "trainer.progress_bar=false",
                        "--run-dir", str(root / f"direct-{seed}"), "--accelerator", "cpu",
                        "--set", f"trainer.threads={threads}"],
                       cwd=REPO, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        times.append(time.perf_counter() - start)
    return times


def _harness(root: Path, table: Path, threads: int, env: dict[str, str]) -> dict[str, float | list[float]]:
    start = time.time()
    subprocess.run([sys.executable, "-m", "experiments", "run", str(table), "--preset", "smoke", "--records", "none",
                    "--run-root", str(root), "--out", str(root / "report"), "--cpus-per-run", str(threads)],
                   cwd=REPO, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    end = time.time()
    runs = sorted((json.loads(p.read_text()) for p in root.glob("*/*/harness.json")), key=lambda r: r["started"])
    return {"wall": end - start, "startup": runs[0]["started"] - start, "windup": end - runs[-1]["finished"],
            "gaps": [b["started"] - a["finished"] for a, b in zip(runs, runs[1:])],
            "runs": [r["finished"] - r["started"] for r in runs]}


def _ray_start(env: dict[str, str]) -> float:
    code = ("import time; t = time.perf_counter(); from experiments.runner import init_ray; r = init_ray(None); "
            "r.cluster_resources(); print(time.perf_counter() - t); r.shutdown()")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, check=True, capture_output=True, text=True)
    return float(out.stdout.strip().splitlines()[-1])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=int, default=3, help="runs per side (seeds 1..N; default 3, at least 2)")
    p.add_argument("--repeats", type=int, default=1, help="alternations direct/harness (default 1)")
    p.add_argument("--out", default=None, help="also write the numbers as JSON here")
    args = p.parse_args()
    if args.runs < 2:
        p.error(f"--runs must be at least 2 (the gaps between runs are measured), got {args.runs}")
    threads = os.cpu_count() or 1
    load = os.getloadavg()[0]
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
            direct += _direct(root / f"d{i}", seeds, threads, env)
            harness.append(_harness(root / f"h{i}", table, threads, env))
        ray_start = _ray_start(env)
    mean = lambda xs: sum(xs) / len(xs)  # noqa: E731
    run = mean(direct)
    gap = mean([g for h in harness for g in h["gaps"]])
    wrapped = mean([r for h in harness for r in h["runs"]]) - run  # a front door's own time, under the harness
    per_run = gap
    startup, windup = mean([h["startup"] for h in harness]), mean([h["windup"] for h in harness])
    wall_d, wall_h = sum(direct) / args.repeats, mean([h["wall"] for h in harness])
    result = {"runs": args.runs, "repeats": args.repeats, "threads": threads, "direct_run_seconds": direct,
              "harness": harness, "per_run_overhead_seconds": per_run, "gap_seconds": gap,
              "front_door_difference_seconds": wrapped, "per_run_overhead_fraction": per_run / run,
              "startup_seconds": startup, "windup_seconds": windup, "ray_start_seconds": ray_start,
              "ratio_harness_to_direct": wall_h / wall_d, "load_average_1min": [load, os.getloadavg()[0]]}
    print(f"{args.runs} smoke runs a side, {threads} CPUs each; load average {load:.1f} before, "
          f"{os.getloadavg()[0]:.1f} after")
    print(f"direct:  {wall_d:7.1f} s ({run:.1f} s a run)")
    print(f"harness: {wall_h:7.1f} s = start-up {startup:.1f} s (Ray alone {ray_start:.1f} s) + runs + gaps "
          f"+ wind-up {windup:.1f} s (report, shut-down); ratio {wall_h / wall_d:.3f}")
    print(f"per run: {per_run:.2f} s between one run's end and the next one's start: "
          f"{100 * per_run / run:.2f}% of a {run:.1f} s smoke run")
    print(f"a front door's own time under the harness less alone: {wrapped:+.1f} s (the same command: load)")
    print(f"per command: {startup + windup:.1f} s, once, whatever the number of runs")
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
