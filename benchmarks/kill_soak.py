"""Kill soak: a smoke run killed with SIGKILL at N seeded moments, resumed each time, compared with an uninterrupted
one.

For each chapter it runs the smoke preset once without interruption (the reference, timed), draws N moments uniformly
over the reference's wall time from ``--seed``, then runs the same command again and kills it at those moments, resuming
it with ``--resume`` after every kill. A moment is a point on the reference's timeline of events (its own log lines and
each epoch's checkpoint): an attempt is killed as long after the moment's last event as the moment was, counted from
when the attempt reaches that event (a resumed one stands at its checkpoint's event once it has started up), or at once
if it reaches a later event first. So the kills spread over the whole run rather than piling up in start-ups, and every
kill lands on a machine faster or slower than the reference's. The finished run must then match the reference exactly:
the learner's weights in the final checkpoint, the success matrix and ``metrics.json`` (timing fields and run-folder
paths left out).

Every kill is printed with where the run stood (the checkpoint's epoch and bucket, the run's last log line and the
newest file under ``strategy_state/`` or the last logged step), so a failure can be replayed with the same seed.
Exit code 1 on any mismatch, 2 on a run that fails outright.

Examples:
    python benchmarks/kill_soak.py --kills 3 --chapter memory          # a quick try
    nice -n 10 python benchmarks/kill_soak.py --kills 10 --seed 0      # both chapters
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
# memory metrics that measure the clock or name the run folder, not what was computed
TIMING_KEYS = {"timing", "attention_plot", "curves_plot"}


def chapter_command(chapter: str, args: argparse.Namespace) -> list[str]:
    if chapter == "lifelong":
        return ["-m", "lifelong.fit", "--strategy", args.strategy, "--tasks", args.tasks, "--preset", "smoke",
                "--seed", str(args.run_seed), "--set", "trainer.progress_bar=false"]
    return ["-m", "memory.fit", "--task", "hallway", "--method", "attention-tuner", "--preset", "smoke",
            "--seed", str(args.run_seed), "--set", f"train.epochs={args.memory_epochs}",
            "--set", "trainer.progress_bar=false", "--set", "data.workers=0"]


def prepare_data(chapter: str, args: argparse.Namespace) -> None:
    """Collect the demonstrations once, so that neither the reference nor an attempt spends its time on them."""
    if chapter == "lifelong":
        from lifelong.fit import options_config, parse_args
        from lifelong.run import demonstrations

        cfg = options_config(parse_args(chapter_command(chapter, args)[2:]), seed=args.run_seed, replay_ratio=None)
        demonstrations(cfg, list(cfg.tasks), progress=False)
    else:
        from memory.config import build_config
        from memory.run import prepare_data as memory_data

        cfg = build_config(task="hallway", method="attention-tuner", preset="smoke", seed=args.run_seed,
                           overrides=["data.workers=0"])
        memory_data(cfg, progress=False)


class Attempt:
    """One process of the run, its output lines kept (with the time each arrived) for the kill report."""

    def __init__(self, argv: list[str], log: Path) -> None:
        self.started = time.time()
        self.lines: list[tuple[float, str]] = []
        self.log = log.open("a", buffering=1)
        # unbuffered: each line's arrival time is the moment it was printed (the start-up mark, the last phase)
        self.proc = subprocess.Popen([sys.executable, *argv], cwd=REPO, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, bufsize=1,
                                     env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append((time.time() - self.started, line.rstrip()))
            self.log.write(line)

    def elapsed(self) -> float:
        return time.time() - self.started

    def started_up(self) -> float | None:
        """Seconds until Lightning announced the Trainer (the end of start-up), or None before that."""
        return next((t for t, line in self.lines if "GPU available" in line), None)

    def last_line(self) -> str:
        """The run's own last log line, else Lightning's (e.g. its restore), else that nothing was printed yet."""
        own = [line for _, line in self.lines if line.startswith(("[", "memory.fit"))]
        if own:
            return own[-1]
        other = [line for _, line in self.lines if line.strip() and not line.startswith((" ", "\t"))]
        return f"before its first own log line (last: {other[-1]})" if other else "starting up (nothing printed yet)"

    def wait(self, timeout: float | None = None) -> int:
        rc = self.proc.wait(timeout)
        self.reader.join()
        self.log.close()
        return rc


def checkpoint_info(run: Path) -> dict[str, Any] | None:
    """Epoch, step and (lifelong) bucket of ``last.ckpt``, or None when there is none yet."""
    import torch

    path = run / "checkpoints" / "last.ckpt"
    if not path.is_file():
        return None
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    info = {"epoch": int(ckpt["epoch"]), "step": int(ckpt["global_step"])}
    d = (ckpt.get("callbacks") or {}).get("StreamDispatcher")
    if d:
        info["bucket"] = (f"bucket {d['ended'] + 1}/{d['num_buckets']} done" if d["started"] == d["ended"]
                          else f"in bucket {d['started'] + 1}/{d['num_buckets']}")
    return info


def newest_state_file(run: Path) -> str:
    """The newest file under ``strategy_state/`` (what the strategy was writing), or the last logged step."""
    root = run / "strategy_state"
    files = [p for p in root.rglob("*") if p.is_file()] if root.is_dir() else []
    if files:
        newest = max(files, key=lambda p: p.stat().st_mtime)
        return f"newest strategy file {newest.relative_to(root)}"
    csv = run / "logs" / "csv" / "metrics.csv"
    if csv.is_file():
        rows = csv.read_text().splitlines()
        if len(rows) > 1:
            header, last = rows[0].split(","), rows[-1].split(",")
            if "step" in header:
                return f"metrics.csv at step {last[header.index('step')]}"
    return "no strategy file or logged step yet"


def own_event(line: str, run: Path) -> str | None:
    """A log line as a timeline event (the run's own lines and Lightning's end of fit), the run folder named <run>."""
    if line.startswith(("[", "memory.fit")) or line.startswith("`Trainer.fit` stopped"):
        return "log: " + line.replace(str(run), "<run>")
    return None


class Progress:
    """Where an attempt stands on the reference's timeline: the last reference event it has reached, and when.

    Events are the run's own log lines and each epoch's ``last.ckpt``; an attempt's event matches the first equal
    reference event at or after the one it stands at (the run is deterministic, so its lines come in the same order).
    """

    def __init__(self, events: list[tuple[float, str]], run: Path, attempt: Attempt, start: int,
                 pending: bool) -> None:
        self.events, self.run, self.attempt = events, run, attempt
        self.at, self.since = start, None if pending else 0.0  # pending: reached at the end of the start-up
        self.lines_read = 0
        ckpt = run / "checkpoints" / "last.ckpt"
        self.mtime = ckpt.stat().st_mtime if ckpt.is_file() else None  # the checkpoint it resumes from

    def _reach(self, key: str) -> None:
        for i in range(self.at, len(self.events)):
            if self.events[i][1] == key:
                if i > self.at or self.since is None:
                    self.at, self.since = i, self.attempt.elapsed()
                return

    def update(self) -> None:
        if self.since is None and self.attempt.started_up() is not None:
            self.since = self.attempt.elapsed()
        while self.lines_read < len(self.attempt.lines):
            key = own_event(self.attempt.lines[self.lines_read][1], self.run)
            self.lines_read += 1
            if key and self.since is not None:
                self._reach(key)
        ckpt = self.run / "checkpoints" / "last.ckpt"
        if ckpt.is_file() and ckpt.stat().st_mtime != self.mtime:
            self.mtime = ckpt.stat().st_mtime
            info = checkpoint_info(self.run)
            if info and self.since is not None:
                self._reach(f"checkpoint: epoch {info['epoch']}")


def reference_run(chapter: str, args: argparse.Namespace, run: Path) -> tuple[float, list[tuple[float, str]]]:
    """The uninterrupted run: its wall time and its events (log lines, each epoch's ``last.ckpt``) with their times."""
    attempt = Attempt([*chapter_command(chapter, args), "--run-dir", str(run)], run.with_suffix(".log"))
    checkpoints: list[tuple[float, str]] = []
    mtime = None
    while attempt.proc.poll() is None:
        ckpt = run / "checkpoints" / "last.ckpt"
        if ckpt.is_file() and ckpt.stat().st_mtime != mtime:
            mtime = ckpt.stat().st_mtime
            key = f"checkpoint: epoch {checkpoint_info(run)['epoch']}"
            if key not in {k for _, k in checkpoints}:
                checkpoints.append((attempt.elapsed(), key))
        time.sleep(0.05)
    total = attempt.elapsed()
    if attempt.wait() != 0:
        raise SystemExit(f"kill_soak: the uninterrupted {chapter} run failed; see {run.with_suffix('.log')}")
    lines = [(t, key) for t, line in attempt.lines if (key := own_event(line, run))]
    return total, sorted([(0.0, "start"), *lines, *checkpoints])


def soak_run(chapter: str, args: argparse.Namespace, run: Path, moments: list[float],
             events: list[tuple[float, str]]) -> list[dict[str, Any]]:
    """The killed run: one attempt per moment, each killed at it, then a last attempt to the end.

    A moment ``m`` is anchored at the last reference event before it, ``m - t`` seconds after it: the attempt is
    killed that long after it reaches that event, or at once when it reaches a later one first (so every kill lands
    however fast the machine runs now). A resumed attempt stands at its checkpoint's event once it has started up.
    """
    kills = []
    log = run.with_suffix(".log")
    for i, moment in enumerate([*moments, None]):
        resumed = (run / "config.yaml").is_file()
        argv = ["-m", chapter_command(chapter, args)[1], "--resume", str(run)] if resumed else \
            [*chapter_command(chapter, args), "--run-dir", str(run)]
        info = checkpoint_info(run) if resumed else None
        start = next((j for j, (_, k) in enumerate(events) if info and k == f"checkpoint: epoch {info['epoch']}"), 0)
        attempt = Attempt(argv, log)
        if moment is None:
            rc = attempt.wait()
            if rc != 0:
                raise SystemExit(f"kill_soak: the last {chapter} attempt exited {rc}; see {log}")
            break
        anchor = max(j for j, (t, _) in enumerate(events) if t <= moment)
        delay = moment - events[anchor][0]
        progress = Progress(events, run, attempt, start, pending=info is not None)
        while attempt.proc.poll() is None:
            progress.update()
            if progress.since is not None and (progress.at > anchor or
                                               (progress.at == anchor and attempt.elapsed() - progress.since >= delay)):
                break
            time.sleep(0.02)
        if attempt.proc.poll() is not None:
            attempt.wait()
            print(f"  kill {i + 1}/{len(moments)}: the run ended by itself {attempt.elapsed():.1f} s into attempt "
                  f"{i + 1}, before its moment; the remaining kills are skipped", flush=True)
            break
        os.kill(attempt.proc.pid, signal.SIGKILL)
        seconds = attempt.elapsed()
        attempt.wait()
        state = checkpoint_info(run)
        where = (f"last.ckpt after epoch {state['epoch'] + 1} (step {state['step']}"
                 f"{', ' + state['bucket'] if 'bucket' in state else ''})" if state else "no last.ckpt yet")
        kill = {"kill": i + 1, "moment": round(moment, 2), "anchor": events[anchor][1], "after_anchor": round(delay, 2),
                "reached": events[progress.at][1], "seconds_into_attempt": round(seconds, 2), "resumed_from": info,
                "checkpoint": state, "phase": attempt.last_line(), "state": newest_state_file(run)}
        kills.append(kill)
        print(f"  kill {i + 1}/{len(moments)} at moment {moment:.1f} s ({delay:.1f} s after \"{events[anchor][1]}\"), "
              f"{seconds:.1f} s into attempt {i + 1}: {where}; {kill['phase']}; {kill['state']}", flush=True)
    return kills


def comparable_metrics(run: Path) -> Any:
    def clean(value: Any) -> Any:
        if isinstance(value, dict):
            return {k: clean(v) for k, v in value.items() if k not in TIMING_KEYS}
        if isinstance(value, list):
            return [clean(v) for v in value]
        if isinstance(value, str):
            return value.replace(str(run), "<run>")
        return value

    return clean(json.loads((run / "metrics.json").read_text()))


def compare(ref: Path, soak: Path) -> list[str]:
    """What differs between two finished run folders (empty: nothing)."""
    import torch

    problems = []
    a = torch.load(ref / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)["state_dict"]
    b = torch.load(soak / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)["state_dict"]
    if a.keys() != b.keys():
        problems.append(f"final weights: other keys ({sorted(set(a) ^ set(b))[:5]})")
    else:
        differ = [k for k in a if not torch.equal(a[k], b[k])]
        if differ:
            problems.append(f"final weights: {len(differ)} of {len(a)} tensors differ ({', '.join(differ[:3])})")
    ma, mb = comparable_metrics(ref), comparable_metrics(soak)
    if ma != mb:
        keys = sorted(k for k in set(ma) | set(mb) if ma.get(k) != mb.get(k))
        problems.append(f"metrics.json differs in {', '.join(keys)}")
    for name in ("success_matrix.csv",):
        if (ref / name).is_file() and (ref / name).read_text() != (soak / name).read_text():
            problems.append(f"{name} differs")
    return problems


def soak(chapter: str, args: argparse.Namespace, work: Path) -> bool:
    started = time.time()
    print(f"[kill_soak] {chapter}: {' '.join(chapter_command(chapter, args)[1:])}", flush=True)
    prepare_data(chapter, args)
    ref, run = work / f"{chapter}-reference", work / f"{chapter}-killed"
    total, events = reference_run(chapter, args, ref)
    rng = random.Random(f"{args.seed}-{chapter}")
    end = events[-1][0]  # up to the run's last line: a kill after it could not land before the process exits
    moments = sorted(rng.uniform(0.0, end) for _ in range(args.kills))
    print(f"[kill_soak] {chapter}: uninterrupted run {total:.1f} s, {len(events)} events on its timeline; kill moments "
          f"(seed {args.seed}): {', '.join(f'{m:.1f}' for m in moments)}", flush=True)
    kills = soak_run(chapter, args, run, moments, events)
    problems = compare(ref, run)
    record = {"command": chapter_command(chapter, args)[1:], "kills_asked": args.kills, "seed": args.seed,
              "moments": moments, "kills": kills, "reference_seconds": total, "problems": problems,
              "seconds": time.time() - started}
    # folder names relative to the work folder, so that the record can be kept with the results
    (work / f"{chapter}-kills.json").write_text(json.dumps(record, indent=2).replace(str(work), "<work>"))
    verdict = "identical to the uninterrupted run" if not problems else "MISMATCH: " + "; ".join(problems)
    print(f"[kill_soak] {chapter}: {len(kills)} kills, resumed each time: {verdict} "
          f"({time.time() - started:.0f} s in all)", flush=True)
    return not problems


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python benchmarks/kill_soak.py", description=__doc__.split("\n\n")[0],
                                epilog="examples:" + __doc__.split("Examples:")[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--kills", type=int, default=10, help="SIGKILLs per chapter (default 10)")
    p.add_argument("--seed", type=int, default=0, help="seed of the kill moments (default 0)")
    p.add_argument("--chapter", choices=("lifelong", "memory", "both"), default="both")
    p.add_argument("--strategy", default="tdgr,ewc", help="lifelong composition (default tdgr,ewc)")
    p.add_argument("--tasks", default="hammer,push-wall",
                   help="lifelong stream (default hammer,push-wall; a third task lengthens every attempt by half)")
    p.add_argument("--memory-epochs", type=int, default=8,
                   help="epochs of the memory run (default 8: the preset's 2 leave seconds of training on a timeline "
                        "of start-up and evaluation)")
    p.add_argument("--run-seed", type=int, default=1, help="the runs' own --seed (default 1)")
    p.add_argument("--work-dir", default=None, help="where the run folders go (default a new temporary folder)")
    p.add_argument("--keep", action="store_true", help="keep the run folders when everything matches")
    args = p.parse_args(argv)
    if args.kills < 0:
        p.error("--kills must be >= 0")
    work = Path(args.work_dir or tempfile.mkdtemp(prefix="kill-soak-"))
    work.mkdir(parents=True, exist_ok=True)
    chapters = ["lifelong", "memory"] if args.chapter == "both" else [args.chapter]
    ok = all([soak(c, args, work) for c in chapters])
    if ok and not args.keep and args.work_dir is None:
        shutil.rmtree(work)
    else:
        print(f"[kill_soak] run folders and logs in {work}", flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
