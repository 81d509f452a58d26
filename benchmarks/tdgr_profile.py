"""Where a generative-replay run's time goes: a real ``lifelong.fit`` run with a timer on each phase.

The run is ``python -m lifelong.fit`` in this process, with the arguments given after ``--`` (default: t-DGR on
hammer, push-wall, faucet-close at ``small``, seed 1, one thread, rollouts in the usual worker processes, one per
core). Each phase's function is wrapped with a timer that counts exclusive wall time (a phase inside another, such
as a checkpoint written by the generator's training, is counted once, in the inner phase):

- generator training (the strategy's ``_train_generator``: the nested Trainer, its steps and checkpoints);
- replay generation and labelling (``generate``: sampling, the previous learner's labels, chunk files);
- replay-quality probe (``measure_quality``: held-out demonstrations, sampling, distances);
- evaluation rollouts (``EvaluationCallback.evaluate_row``: every success-matrix row);
- learner steps (``Learner.training_step``, the optimiser steps it takes);
- checkpoint writes (``AtomicCheckpointIO.save_checkpoint``);
- the rest (demonstrations, data set-up, Lightning's loop, logging): the run's wall time less the above.

It prints each phase's seconds and share, per bucket and in all, and writes them as JSON with ``--json``, with
each phase's CPU seconds of this process beside the wall seconds (``cpu_phases``): with one thread the CPU time
depends far less on what else the machine runs, so runs made under different loads compare by it (the rollout
workers' own CPU time is not in it: evaluation's CPU seconds are this process's share only).

Usage::

    python benchmarks/tdgr_profile.py [--json profile.json] [-- LIFELONG.FIT ARGS]
    python benchmarks/tdgr_profile.py -- --strategy dgr --tasks hammer,push-wall --preset small --seed 1
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

DEFAULT = ["--strategy", "tdgr", "--tasks", "hammer,push-wall,faucet-close", "--preset", "small", "--seed", "1",
           "--set", "trainer.threads=1", "--set", "trainer.progress_bar=false"]


class PhaseTimer:
    """Exclusive wall time per phase, by bucket (the bucket whose start fired last when the time is spent)."""

    def __init__(self) -> None:
        self.seconds: dict[str, dict[int, float]] = defaultdict(lambda: defaultdict(float))
        self.cpu_seconds: dict[str, dict[int, float]] = defaultdict(lambda: defaultdict(float))
        self.stack: list[list] = []  # [phase, start, cpu start, wall and cpu time spent in inner phases]
        self.dispatcher = None

    @property
    def bucket(self) -> int:
        return max(0, int(getattr(self.dispatcher, "started", 0)))

    def wrap(self, owner: type, name: str, phase: str) -> None:
        original = getattr(owner, name)
        timer = self

        @functools.wraps(original)
        def timed(*args, **kwargs):
            timer.stack.append([phase, time.perf_counter(), time.process_time(), 0.0, 0.0])
            try:
                return original(*args, **kwargs)
            finally:
                ph, start, cpu_start, inner, cpu_inner = timer.stack.pop()
                spent, cpu_spent = time.perf_counter() - start, time.process_time() - cpu_start
                timer.seconds[ph][timer.bucket] += spent - inner
                timer.cpu_seconds[ph][timer.bucket] += cpu_spent - cpu_inner
                if timer.stack:
                    timer.stack[-1][3] += spent
                    timer.stack[-1][4] += cpu_spent

        setattr(owner, name, timed)

    def watch(self, dispatcher_cls: type) -> None:
        """Remember the run's stream dispatcher (it knows the current bucket)."""
        init, timer = dispatcher_cls.__init__, self

        @functools.wraps(init)
        def remembered(self, *args, **kwargs):
            init(self, *args, **kwargs)
            timer.dispatcher = self

        dispatcher_cls.__init__ = remembered


def main() -> int:
    argv = sys.argv[1:]
    fit_args = argv[argv.index("--") + 1:] if "--" in argv else DEFAULT
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", default=None, help="write the phases' seconds here")
    args = p.parse_args(argv[: argv.index("--")] if "--" in argv else argv)

    from callbacks.checkpoint import AtomicCheckpointIO
    from callbacks.evaluation import EvaluationCallback
    from callbacks.replay.tdgr import ReplayStrategy
    from lifelong import fit
    from lifelong.learner import Learner
    from lifelong.strategy import StreamDispatcher

    timer = PhaseTimer()
    timer.watch(StreamDispatcher)
    timer.wrap(ReplayStrategy, "_train_generator", "generator training")
    timer.wrap(ReplayStrategy, "generate", "replay generation and labelling")
    timer.wrap(ReplayStrategy, "measure_quality", "replay-quality probe")
    timer.wrap(EvaluationCallback, "evaluate_row", "evaluation rollouts")
    timer.wrap(Learner, "training_step", "learner steps")
    timer.wrap(AtomicCheckpointIO, "save_checkpoint", "checkpoint writes")
    with tempfile.TemporaryDirectory() as tmp:
        run_args = list(fit_args)
        if "--run-dir" not in run_args:
            run_args += ["--run-dir", str(Path(tmp) / "run")]
        load = os.getloadavg()[0]
        start, cpu_start = time.perf_counter(), time.process_time()
        rc = fit.main(run_args)
        total, cpu_total = time.perf_counter() - start, time.process_time() - cpu_start
    if rc != 0:
        print(f"tdgr_profile: lifelong.fit exited with {rc}", file=sys.stderr)
        return rc
    phases = {ph: dict(by_bucket) for ph, by_bucket in timer.seconds.items()}
    cpu_phases = {ph: dict(by_bucket) for ph, by_bucket in timer.cpu_seconds.items()}
    measured = sum(sum(v.values()) for v in phases.values())
    cpu_measured = sum(sum(v.values()) for v in cpu_phases.values())
    print(f"lifelong.fit {' '.join(fit_args)}")
    print(f"wall {total:.0f} s, CPU {cpu_total:.0f} s; load average {load:.1f} before, {os.getloadavg()[0]:.1f} after, "
          f"{os.cpu_count()} cores")
    buckets = sorted({b for v in phases.values() for b in v})
    print(f"{'phase':34s} {'seconds':>9s} {'share':>7s}  " + " ".join(f"{'b' + str(b + 1):>7s}" for b in buckets))
    for ph, by_bucket in sorted(phases.items(), key=lambda kv: -sum(kv[1].values())):
        s = sum(by_bucket.values())
        print(f"{ph:34s} {s:9.1f} {100 * s / total:6.1f}%  "
              + " ".join(f"{by_bucket.get(b, 0.0):7.1f}" for b in buckets))
    print(f"{'the rest':34s} {total - measured:9.1f} {100 * (total - measured) / total:6.1f}%")
    print("CPU seconds: " + ", ".join(f"{ph} {sum(v.values()):.0f}" for ph, v in cpu_phases.items())
          + f", the rest {cpu_total - cpu_measured:.0f}")
    if args.json:
        Path(args.json).write_text(json.dumps({
            "command": fit_args, "wall_seconds": total, "cpu_seconds": cpu_total, "load_average": load,
            "phases": phases, "rest_seconds": total - measured,
            "cpu_phases": cpu_phases, "cpu_rest_seconds": cpu_total - cpu_measured}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
