"""Before against after in one run: ``tdgr_profile.py`` in two checkouts at once, and each phase's ratio.

Two checkouts of the project (say a worktree of the commit before a speed change and one of the commit after it)
each run the same ``lifelong.fit`` command under this checkout's ``benchmarks/tdgr_profile.py`` (so both count
the same phases), side by side, started together: both see the same machine and the same neighbours, which
profiles run hours apart do not. Each phase's ratio before/after is printed in wall seconds and in CPU seconds of
the run's process; the CPU ratio is the one to quote when the two finish far apart (the slower one then has the
machine to itself for a while, which flatters it in wall time only).

Usage::

    git worktree add --detach ../before bd67674
    python benchmarks/profile_compare.py ../before . [--json compare.json] [-- LIFELONG.FIT ARGS]

The default ``lifelong.fit`` arguments are ``tdgr_profile.py``'s (t-DGR on hammer, push-wall, faucet-close at
``small``, seed 1, one thread). A lever that is a config key compares within one checkout: give it twice and the
two values with ``--before-set`` and ``--after-set`` (each a ``--set`` item added to that side's command)::

    python benchmarks/profile_compare.py . . --before-set trainer.precision=32-true \
        --after-set trainer.precision=bf16-mixed -- --strategy tdgr --tasks hammer,push-wall --preset small
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

PROFILE = Path(__file__).resolve().with_name("tdgr_profile.py")


def _start(tree: Path, out: Path, fit_args: list[str], log: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = [sys.executable, str(PROFILE), "--json", str(out)] + (["--", *fit_args] if fit_args else [])
    return subprocess.Popen(cmd, cwd=tree, env=env, stdout=log.open("w"), stderr=subprocess.STDOUT)


def _commit(tree: Path) -> str:
    """The checkout's commit, with ``+changes`` when its tracked files differ from it."""
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=tree, capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(["git", "diff", "--quiet", "HEAD"], cwd=tree).returncode != 0
    return (head or "unknown") + ("+changes" if dirty else "")


def _totals(profile: dict, key: str, rest: str) -> dict[str, float]:
    totals = {ph: sum(by_bucket.values()) for ph, by_bucket in profile[key].items()}
    totals["the rest"] = profile[rest]
    return totals


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    fit_args = argv[argv.index("--") + 1:] if "--" in argv else []
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("before", type=Path, help="checkout of the code before the change")
    p.add_argument("after", type=Path, help="checkout of the code after the change")
    p.add_argument("--json", default=None, help="write both profiles and the ratios here")
    p.add_argument("--before-set", action="append", default=[], metavar="KEY=VALUE",
                   help="a --set item for the before side only (repeatable)")
    p.add_argument("--after-set", action="append", default=[], metavar="KEY=VALUE",
                   help="a --set item for the after side only (repeatable)")
    args = p.parse_args(argv[: argv.index("--")] if "--" in argv else argv)
    if (args.before_set or args.after_set) and not fit_args:
        p.error("--before-set/--after-set need the lifelong.fit arguments after --")
    sides = {"before": args.before_set, "after": args.after_set}
    side_args = {side: fit_args + [a for item in items for a in ("--set", item)] for side, items in sides.items()}
    trees = {"before": args.before.resolve(), "after": args.after.resolve()}
    for side, tree in trees.items():
        if not (tree / "lifelong" / "fit.py").is_file():
            p.error(f"{side} checkout {tree} has no lifelong/fit.py: give the root of a checkout of this project")

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        procs = {side: _start(tree, tmp / f"{side}.json", side_args[side], tmp / f"{side}.log")
                 for side, tree in trees.items()}
        print(f"profile_compare: before {_commit(trees['before'])} {' '.join(args.before_set)} and after "
              f"{_commit(trees['after'])} {' '.join(args.after_set)}, side by side", flush=True)
        failed = [side for side, proc in procs.items() if proc.wait() != 0]
        logs = {side: (tmp / f"{side}.log").read_text() for side in trees}
        for side in trees:
            print(f"--- {side} ---\n{logs[side].rstrip()}")
        if failed:
            print(f"profile_compare: the {' and '.join(failed)} profile failed (its output is above)", file=sys.stderr)
            return 1
        profiles = {side: json.loads((tmp / f"{side}.json").read_text()) for side in trees}

    wall = {side: _totals(prof, "phases", "rest_seconds") for side, prof in profiles.items()}
    cpu = {side: _totals(prof, "cpu_phases", "cpu_rest_seconds") for side, prof in profiles.items()}
    phases = sorted(set(wall["before"]) | set(wall["after"]), key=lambda ph: -wall["before"].get(ph, 0.0))
    ratios = {}
    print(f"\n{'phase':34s} {'wall before':>11s} {'after':>8s} {'ratio':>7s}   {'CPU before':>10s} {'after':>8s} "
          f"{'ratio':>7s}")
    rows = [(ph, wall["before"].get(ph, 0.0), wall["after"].get(ph, 0.0), cpu["before"].get(ph, 0.0),
             cpu["after"].get(ph, 0.0)) for ph in phases]
    rows.append(("total", profiles["before"]["wall_seconds"], profiles["after"]["wall_seconds"],
                 profiles["before"]["cpu_seconds"], profiles["after"]["cpu_seconds"]))
    for ph, wb, wa, cb, ca in rows:
        ratios[ph] = {"wall": wb / wa if wa else None, "cpu": cb / ca if ca else None}
        shown = {k: f"{r:6.2f}x" if r is not None else "      -" for k, r in ratios[ph].items()}
        print(f"{ph:34s} {wb:11.1f} {wa:8.1f} {shown['wall']}   {cb:10.1f} {ca:8.1f} {shown['cpu']}")
    if args.json:
        Path(args.json).write_text(json.dumps({"commits": {k: _commit(v) for k, v in trees.items()},
                                               "sets": sides, "profiles": profiles, "ratios": ratios}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
