"""Run a table's runs as Ray tasks, each the front-door command in its own run folder.

Every run is one Ray task asking for ``cpus_per_run`` CPUs (and ``gpus_per_run`` GPUs), which starts
``python -m lifelong.fit`` or ``python -m memory.fit`` as a child process with ``--set <threads key>=cpus_per_run``:
a run started here is exactly a run a user could start by hand. The task holds the run folder's lock
(:class:`experiments.state.RunLock`) while its child runs, so no two harnesses ever run one folder; the child dies
with the task (``PR_SET_PDEATHSIG`` on Linux), and the task stops its child within a second of the harness' death
when both share a machine (it watches the harness' process; Ray's own cleanup of a dead driver's tasks can take
much longer): killing the harness loses at most the runs' own last epochs. A run folder that a front door
started by hand holds (``run.lock``) is left alone, as one that another harness runs.

Running a table again skips its finished runs, resumes the stopped ones with ``--resume`` and starts the rest. A
run whose command fails is retried once (resumed where it left off), then marked ``failed`` with its log's tail;
one that exits 2 (a usage error or a damaged run folder, which a retry cannot mend) is marked ``failed`` at once.
"""

from __future__ import annotations

import ctypes
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from configs import UsageError
from configs.kernel import sigterm_interrupts
from configs.run import folder_in_use
from experiments.state import (
    LOG_FILE,
    RunLock,
    RunState,
    after_done,
    log_tail,
    read_harness,
    run_dir,
    state_of,
    write_harness,
)
from experiments.table import GENERATIVE, RunSpec

ATTEMPTS = 2  # the first try and one retry
USAGE_EXIT = 2  # the front doors' exit code for a usage error or a damaged run folder: a retry cannot succeed
HEARTBEAT_SECONDS = 30.0
WATCH_SECONDS = 0.5  # how often a task looks whether its harness is still alive


class HarnessGone(Exception):
    """The harness that started this task died: its run was stopped, to be resumed by the next harness."""


@dataclass(frozen=True)
class Process:
    """One process, told apart from a later one that reuses its pid by its start time (Linux)."""

    host: str
    pid: int
    started: str | None

    @classmethod
    def this(cls) -> Process:
        return cls(socket.gethostname(), os.getpid(), _start_time(os.getpid()))

    def alive(self) -> bool:
        """False only when this process is known to be gone; a process on another machine counts as alive."""
        if self.host != socket.gethostname() or self.started is None:
            return True
        return _start_time(self.pid) == self.started


def _start_time(pid: int) -> str | None:
    """The start time of process ``pid`` (``None`` when it is gone, or a zombie: dead, not yet reaped)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2:].split()  # from field 3 on, after the name (which may hold spaces)
    return None if fields[0] in ("Z", "X") else fields[19]


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def child_env(threads: int) -> dict[str, str]:
    env = dict(os.environ)
    for key in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        env[key] = str(threads)
    env.setdefault("MPLBACKEND", "Agg")
    env.setdefault("SDL_AUDIODRIVER", "dummy")
    env.setdefault("SDL_VIDEODRIVER", "dummy")
    return env


def _run_logged(cmd: list[str], path: Path, threads: int, attempt: int, harness: Process | None = None) -> int:
    """Run ``cmd`` with its output appended to the run's log, beating the harness' heartbeat; its exit code.

    Raises:
        HarnessGone: ``harness`` died; the child was killed.
    """
    with open(path / LOG_FILE, "ab") as log:
        log.write(f"\n[experiments] attempt {attempt} on {socket.gethostname()}: {' '.join(cmd[1:])}\n".encode())
        log.flush()
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env=child_env(threads),
                                preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None)
        beat = time.time()
        while True:
            try:
                return proc.wait(timeout=WATCH_SECONDS if harness else HEARTBEAT_SECONDS)
            except subprocess.TimeoutExpired:
                pass
            if harness is not None and not harness.alive():
                proc.kill()
                proc.wait()
                raise HarnessGone(str(harness.pid))
            if time.time() - beat >= HEARTBEAT_SECONDS:
                write_harness(path, heartbeat=time.time())
                beat = time.time()


def seconds_before(prior: dict[str, Any], *, trained: bool) -> float:
    """The run's own seconds before this attempt, from its ``harness.json`` (``prior``).

    An after step's seconds are kept apart (``after_seconds``), so a shared run's time stays its own; an attempt
    that was killed wrote no seconds, so it counts up to its last heartbeat (or its after step's start). A run done
    before starts again from 0 (it is run anew), unless it is ``trained`` and only its after step is left.
    """
    spent = float(prior.get("seconds") or 0.0) if prior.get("state") != "done" or trained else 0.0
    if prior.get("state") == "running" and isinstance(prior.get("started"), (int, float)):
        ends = [t for t in (prior.get("heartbeat"), prior.get("after_started")) if isinstance(t, (int, float))]
        if ends:
            spent += max(0.0, min(ends) - prior["started"])
    return spent


def execute(spec: RunSpec, folder: str, threads: int, accelerator: str | None, attempt: int,
            from_previous: bool = False, harness: Process | None = None) -> dict[str, Any]:
    """Run (or resume) one run in ``folder`` to its end; the body of a Ray task, usable without Ray too.

    ``harness`` is the process that asked for the run: when it dies, the run is stopped where it stands (its
    ``harness.json`` stays ``running``, which an unlocked folder reads as stopped) and the task ends.

    Returns:
        ``{"run_id", "rc", "seconds", "host"}``; ``rc`` is ``None`` when another process holds the run.
    """
    path = Path(folder)
    path.mkdir(parents=True, exist_ok=True)
    lock = RunLock(path)
    for _ in range(10):  # another process may be looking at the lock for an instant (``status``)
        if lock.acquire():
            break
        time.sleep(0.2)
    else:
        return {"run_id": spec.run_id, "rc": None, "seconds": 0.0, "host": socket.gethostname(), "busy": True}
    if folder_in_use(path):  # a front door started by hand trains it
        lock.release()
        return {"run_id": spec.run_id, "rc": None, "seconds": 0.0, "host": socket.gethostname(), "busy": True}
    try:
        start = time.time()
        prior = read_harness(path)
        trained = (path / "metrics.json").is_file()
        spent = seconds_before(prior, trained=trained)
        resume = trained or (path / "config.yaml").is_file()
        if trained:  # only the table's after step is left
            cmd = spec.after_command(path, threads=threads, python=sys.executable)
        else:
            cmd = spec.command(path, threads=threads, resume=resume, python=sys.executable, accelerator=accelerator,
                               from_previous=from_previous)
        write_harness(path, state="running", attempt=attempt, host=socket.gethostname(), node=_ray_node(),
                      started=start, command=["python", *cmd[1:]], resumed=resume, error=None, heartbeat=None,
                      after_started=start if trained else None)
        rc = _run_logged(cmd, path, threads, attempt, harness)
        fit_seconds = 0.0 if trained else time.time() - start
        finished = rc == 0 and (path / "metrics.json").is_file()
        if rc == 0 and not finished:
            rc = 1  # a front door that exits 0 without metrics did not finish the run
        if finished and spec.after and not trained:
            cmd = spec.after_command(path, threads=threads, python=sys.executable)
            write_harness(path, command=["python", *cmd[1:]], after_started=time.time())
            rc = _run_logged(cmd, path, threads, attempt, harness)
        if spec.after and rc == 0:
            if (path / str(spec.after_writes)).is_file():
                done = [d for d in read_harness(path).get("after_done") or [] if d != list(spec.after)]
                write_harness(path, after_done=[*done, list(spec.after)])
            else:
                rc = 1  # the after step exited 0 without its result
        finished = rc == 0 and after_done(path, spec)
        seconds = time.time() - start
        extra = {"after_seconds": seconds - fit_seconds} if spec.after else {}
        write_harness(path, state="done" if finished else "failed", rc=rc, seconds=spent + fit_seconds,
                      finished=time.time(), error=None if finished else log_tail(path), **extra)
        return {"run_id": spec.run_id, "rc": rc, "seconds": seconds, "host": socket.gethostname()}
    except HarnessGone:
        return {"run_id": spec.run_id, "rc": None, "seconds": time.time() - start, "host": socket.gethostname(),
                "stopped": True}
    finally:
        lock.release()


def _ray_node() -> str | None:
    """The Ray node this task runs on (``None`` outside Ray)."""
    try:
        import ray

        return ray.get_runtime_context().get_node_id() if ray.is_initialized() else None
    except Exception:  # noqa: BLE001 - only informative
        return None


@dataclass
class Progress:
    """A live line (a terminal) or plain lines (a pipe): done / running / failed / left, elapsed, remaining.

    In a pipe (a background log) a line is written at every event and, between events, every ``every`` seconds.
    """

    table: str
    total: int
    stream: Any = sys.stderr
    live: bool | None = None
    every: float = 600.0

    def __post_init__(self) -> None:
        if self.live is None:
            self.live = bool(getattr(self.stream, "isatty", lambda: False)())
        self.start = time.time()
        self._last = ""
        self._written = self.start

    def line(self, counts: dict[str, int], remaining: float | None) -> str:
        left = sum(counts.get(k, 0) for k in ("not started", "stopped", "trained", "outdated"))
        eta = f", about {format_seconds(remaining)} left" if remaining is not None else ""
        return (f"[experiments] {self.table}: {counts.get('done', 0)}/{self.total} done, "
                f"{counts.get('running', 0)} running, {counts.get('failed', 0)} failed, {left} left; "
                f"{format_seconds(time.time() - self.start)} elapsed{eta}")

    def update(self, counts: dict[str, int], remaining: float | None, *, event: str | None = None) -> None:
        text = self.line(counts, remaining)
        if self.live:
            if event:
                self.stream.write("\r\033[K" + event + "\n")
            self.stream.write("\r\033[K" + text)
        else:  # _last: the counts line last written, so an event whose counts a quiet refresh saw first still has it
            if event:
                self.stream.write(event + "\n")
            if (text != self._last and event) or time.time() - self._written >= self.every:
                self.stream.write(text + "\n")
                self._last, self._written = text, time.time()
        self.stream.flush()

    def close(self) -> None:
        if self.live:
            self.stream.write("\n")
            self.stream.flush()


def format_seconds(s: float | None) -> str:
    if s is None:
        return "n/a"
    s = int(round(s))
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return f"{h} h {m:02d} min" if h else (f"{m} min {sec:02d} s" if m else f"{sec} s")


def seconds_left_by_buckets(folder: Path) -> float | None:
    """A begun lifelong run's time left from its own ``timing.json``: its mean seconds a finished bucket times the
    buckets left (an underestimate for generative replay, whose buckets grow); None before its first bucket ends."""
    try:
        timing = json.loads((Path(folder) / "timing.json").read_text())
        at = [float(t) for t in timing["seconds_at_row"] if t is not None]
        rows = len(timing["rows"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    finished = len(at) - 1  # the first row is before training
    if finished < 1 or rows - 1 <= finished:
        return None
    return (at[-1] - at[0]) / finished * (rows - 1 - finished)


def _kind(spec: RunSpec) -> tuple[str, bool]:
    """A run's kind for the time-left estimate: generative replay trains a generator besides the learner (slower)."""
    return spec.chapter, spec.chapter == "lifelong" and spec.method in GENERATIVE


def estimate_remaining(states: Sequence[RunState], slots: int) -> float | None:
    """Time left: the mean duration of the finished runs of each run's row (its axes but the seed), else a begun
    run's own pace (:func:`seconds_left_by_buckets`), else the mean of its method's finished runs, else of its
    kind's (a lifelong generative-replay method: t-DGR, DGR, CRIL; or not), else of all, times the runs left,
    spread over ``slots`` parallel runs."""
    done = [s for s in states if s.state == "done" and s.seconds]
    rows_done = {d.spec.group() for d in done}
    own: dict[str, float] = {}
    for s in states:
        if s.state in ("running", "stopped") and s.spec.group() not in rows_done:
            left = seconds_left_by_buckets(s.folder)
            if left is not None:
                own[s.spec.run_id] = left
    if not done and any(s.state != "done" and s.spec.run_id not in own for s in states):
        return None
    by: dict[Any, list[float]] = {}
    for s in done:
        for key in (s.spec.group(), s.spec.method, _kind(s.spec)):
            by.setdefault(key, []).append(float(s.seconds))
    overall = [float(s.seconds) for s in done]
    total = 0.0
    for s in states:
        if s.state == "done":
            continue
        if s.spec.run_id in own:
            total += own[s.spec.run_id]
            continue
        seconds = by.get(s.spec.group()) or by.get(s.spec.method) or by.get(_kind(s.spec)) or overall
        mean = sum(seconds) / len(seconds)
        if s.state == "running" and s.seconds:
            total += max(0.0, mean - float(s.seconds))
        else:
            total += mean
    return total / max(1, slots)


def init_ray(address: str | None, *, num_cpus: int | None = None) -> Any:
    """Connect to the Ray cluster at ``address``, or start Ray embedded on this machine (all its CPUs).

    Raises:
        UsageError: Ray is not installed, or no cluster answers at ``address``.
    """
    try:
        import ray
    except ImportError:
        raise UsageError("the experiments harness needs Ray: pip install 'ray>=2.40'") from None
    if ray.is_initialized():
        return ray
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    os.environ.setdefault("RAY_ACCEL_ENV_VAR_OVERRIDE_ON_ZERO", "0")
    kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "logging_level": "ERROR",
                              "configure_logging": True}
    try:
        if address:
            ray.init(address=address, **kwargs)
        else:
            ray.init(address="local", num_cpus=num_cpus or os.cpu_count() or 1,
                     object_store_memory=80 * 1024 * 1024, **kwargs)
    except (ConnectionError, RuntimeError, ValueError) as err:
        where = f"at {address!r}" if address else "embedded"
        raise UsageError(f"could not start Ray {where}: {err}") from None
    return ray


def check_resources(cpus_per_run: int, gpus_per_run: float, parallel: int | None) -> None:
    """Refuse resources no run can have (before any run, and before a dry run prints commands that would fail)."""
    if cpus_per_run < 1:
        raise UsageError(f"--cpus-per-run {cpus_per_run}: must be at least 1")
    if gpus_per_run < 0:
        raise UsageError(f"--gpus-per-run {gpus_per_run:g}: must be 0 or more")
    if parallel is not None and parallel < 1:
        raise UsageError(f"--parallel {parallel}: must be at least 1")


def worker_failure(err: BaseException) -> str:
    """One line for a run whose Ray worker died under it (Ray's message without its stack or memory table).

    Examples:
        >>> import ray.exceptions
        >>> worker_failure(ray.exceptions.OutOfMemoryError("1 worker(s) were killed due to the node running low on "
        ...     "memory. Memory on the node (IP: 10.0.0.1, ID: ab) was 22.52GB used / 23.54GB limit (0.956757)"))
        'Ray stopped it: the node ran low on memory (22.52GB used of 23.54GB; Ray stops work above 95%)'
    """
    import re

    import ray.exceptions

    text = str(err)
    if isinstance(err, ray.exceptions.OutOfMemoryError):
        used = re.search(r"was ([\d.]+\s*GB) used / ([\d.]+\s*GB) limit", text)
        where = f"{used[1]} used of {used[2]}; " if used else ""
        return f"Ray stopped it: the node ran low on memory ({where}Ray stops work above 95%)"
    first = next((ln.strip() for ln in text.splitlines() if ln.strip()), "")
    return f"its Ray worker died ({type(err).__name__}: {first[:200]})" if first else \
        f"its Ray worker died ({type(err).__name__})"


def run_order(specs: Sequence[RunSpec], states: dict[str, RunState]) -> list[RunSpec]:
    """The runs left to run, in the order to run them: those begun before (stopped, or trained with only their after
    step left) first, so that what was started ends first; then the rest, each group in table order."""
    todo = [s for s in specs if states[s.run_id].state not in ("done", "running")]
    return sorted(todo, key=lambda s: states[s.run_id].state not in ("stopped", "trained"))


def run_all(specs: Sequence[RunSpec], *, run_root: str | Path, records: str | Path | None, cpus_per_run: int,
            gpus_per_run: float = 0.0, address: str | None = None, progress: Progress | None = None,
            on_event: Callable[[str], None] | None = None, from_previous: bool = False,
            parallel: int | None = None) -> list[RunState]:
    """Run every spec not yet done, on Ray, at most ``parallel`` at a time (default: as many as the CPUs
    allow), in :func:`run_order`; return the final states.

    Raises:
        UsageError: bad resources, or Ray cannot start.
    """
    check_resources(cpus_per_run, gpus_per_run, parallel)
    states = {s.run_id: state_of(s, run_root, records) for s in specs}
    todo = run_order(specs, states)
    if not todo:
        if on_event:
            on_event("[experiments] nothing to run: every run is done or running elsewhere")
        return [states[s.run_id] for s in specs]
    ray = init_ray(address)
    cluster_cpus = int(ray.cluster_resources().get("CPU", 0))
    if cluster_cpus < cpus_per_run:
        raise UsageError(f"--cpus-per-run {cpus_per_run}: the Ray cluster has {cluster_cpus} CPUs")
    if gpus_per_run > ray.cluster_resources().get("GPU", 0):
        raise UsageError(f"--gpus-per-run {gpus_per_run:g}: the Ray cluster has "
                         f"{ray.cluster_resources().get('GPU', 0):g} GPUs")
    slots = max(1, cluster_cpus // cpus_per_run)
    if parallel is not None:
        slots = min(slots, parallel)
    accelerator = "gpu" if gpus_per_run > 0 else "cpu"
    task = ray.remote(execute).options(num_cpus=cpus_per_run, num_gpus=gpus_per_run, max_retries=0)
    by_id = {s.run_id: s for s in specs}
    harness = Process.this()
    attempts: dict[str, int] = {}
    pending: dict[Any, str] = {}
    queue: list[RunSpec] = list(todo)

    def submit(spec: RunSpec) -> None:
        attempts[spec.run_id] = attempts.get(spec.run_id, 0) + 1
        folder = str(run_dir(run_root, spec).resolve())
        ref = task.remote(spec, folder, cpus_per_run, accelerator, attempts[spec.run_id], from_previous, harness)
        pending[ref] = spec.run_id

    def counts() -> dict[str, int]:
        c: dict[str, int] = {}
        for st in states.values():
            c[st.state] = c.get(st.state, 0) + 1
        return c

    def report(event: str | None = None) -> None:
        if event and on_event:
            on_event(event)
        if progress:
            progress.update(counts(), estimate_remaining(list(states.values()), slots), event=event)

    # SIGTERM (a scheduler's or `kill`'s stop) ends the harness as Ctrl-C does: one line, exit 130, its runs stopped
    # with it (they resume when the command runs again). Set after Ray starts: Ray's own handler aborts with a dump.
    with sigterm_interrupts():
        # At most `slots` runs are handed to Ray at once; the rest wait here, in table order.
        while queue and len(pending) < slots:
            submit(queue.pop(0))
        report(f"[experiments] {len(todo)} to run ({sum(1 for s in todo if states[s.run_id].state == 'stopped')} "
               f"to resume), {len(specs) - len(todo)} done or running elsewhere; {slots} at a time")
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=2.0)
            for ref in ready:
                run_id = pending.pop(ref)
                spec = by_id[run_id]
                try:
                    result = ray.get(ref)
                except Exception as err:  # noqa: BLE001 - a Ray worker that died: counted as a failed attempt
                    result = {"run_id": run_id, "rc": -1, "seconds": 0.0, "error": worker_failure(err)}
                    folder = run_dir(run_root, spec)
                    if folder.is_dir():  # the run's log says why it ended
                        with open(folder / LOG_FILE, "a") as log:
                            log.write(f"\n[experiments] attempt {attempts[run_id]} ended: {result['error']}\n")
                if result.get("busy"):
                    states[run_id] = state_of(spec, run_root, records)
                    report(f"[experiments] {run_id}: held by another process, left to it")
                    continue
                if result["rc"] == 0:
                    states[run_id] = state_of(spec, run_root, records)
                    report(f"[experiments] {run_id}: done in {format_seconds(result['seconds'])}")
                elif attempts[run_id] < ATTEMPTS and result["rc"] != USAGE_EXIT:
                    why = result.get("error") or f"exited with {result['rc']}"
                    report(f"[experiments] {run_id}: {why}; retrying (resumes where it stopped)")
                    queue.insert(0, spec)
                else:
                    states[run_id] = state_of(spec, run_root, records)
                    tail = states[run_id].error or ""
                    why = result.get("error") or f"exit {result['rc']}" + (
                        ", a usage error or a damaged run folder: not retried" if result["rc"] == USAGE_EXIT else "")
                    report(f"[experiments] {run_id}: failed ({why}); log tail:\n"
                           + "\n".join("    " + ln for ln in tail.splitlines()[-10:]))
            while queue and len(pending) < slots:
                submit(queue.pop(0))
            # refresh the running/left counts of runs Ray has started
            for run_id in pending.values():
                st, before = state_of(by_id[run_id], run_root, records), states[run_id].state
                states[run_id] = st
                if st.state == "running" and before != "running":
                    report(f"[experiments] {run_id}: running (attempt {attempts[run_id]}), its output in "
                           f"{run_dir(run_root, by_id[run_id]) / LOG_FILE}")
            report()
    if progress:
        progress.close()
    return [states[s.run_id] for s in specs]
