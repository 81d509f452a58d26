"""What t-DGR replays beyond a task's real length: energy distances from the runs' ``replay_quality.json``.

With ``replay_length: global`` t-DGR replays every past task at timesteps 0..L-1, L the longest trajectory seen so
far, while a task's demonstrations end at its own length (they stop at success). The quality probe records, for
every past task whose length is below L, two energy distances to that task's last real states (the states of its
demonstrations' last steps): of the states generated at the timesteps beyond its length
(``beyond_length_energy``), and of those generated at its last real timesteps (``last_steps_energy``, the same
probe where real states exist, as the yardstick). This prints them per run, bucket and task, and their means.

Usage::

    python benchmarks/replay_beyond_length.py RUN_DIR [RUN_DIR ...] [--bucket last|all] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def rows_of(run: Path, bucket: str) -> list[dict]:
    """The probe's beyond-length records of one run (the last bucket's, or every bucket's)."""
    path = run / "replay_quality.json"
    if not path.is_file():
        raise SystemExit(f"replay_beyond_length: error: {path} not found (a t-DGR run folder is needed)")
    records = [r for r in json.loads(path.read_text())["records"] if "beyond_length_energy" in r]
    if not records:
        return []
    if bucket == "last":
        last = max(r["bucket"] for r in records)
        records = [r for r in records if r["bucket"] == last]
    return [{"run": run.name, "bucket": r["bucket"], "task": r["task_name"], "steps": int(r["beyond_length_steps"]),
             "beyond": float(r["beyond_length_energy"]), "last": float(r["last_steps_energy"]),
             "held_out": float(r["energy_distance"])} for r in records]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", type=Path, help="t-DGR run folders (replay_length: global)")
    p.add_argument("--bucket", choices=("last", "all"), default="last",
                   help="the records of each run's last bucket (default) or of every bucket")
    p.add_argument("--json", type=Path, default=None, help="also write the rows as JSON here")
    args = p.parse_args(argv)
    rows = [row for run in args.runs for row in rows_of(run, args.bucket)]
    if not rows:
        print("no beyond-length records (replay_length per_task, or runs older than the probe)")
        return 0
    print("| run | bucket | task | steps beyond | energy beyond length | energy at last real steps | held-out energy |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['run']} | {r['bucket']} | {r['task']} | {r['steps']} | {r['beyond']:.3f} | {r['last']:.3f} | "
              f"{r['held_out']:.3f} |")
    n = len(rows)

    def mean(key: str) -> float:
        return sum(r[key] for r in rows) / n

    print(f"\nmean over {n} (run, bucket, task) records: energy beyond length {mean('beyond'):.3f}, at the last "
          f"real steps {mean('last'):.3f}, held-out {mean('held_out'):.3f}; {mean('steps'):.0f} steps beyond")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
