"""Where a table's runs stand, read from their run folders alone (so ``status`` works from any terminal).

A run is

* ``done``: its ``metrics.json`` is in its run folder or in its committed record;
* ``running``: a harness holds the lock of its run folder (``harness.lock``; released by the kernel when the
  process holding it dies, so a killed harness never leaves a run marked as running), or a front door started by
  hand holds the folder (``run.lock``, :func:`configs.run.hold_folder`);
* ``failed``: the harness' last attempts ended with an error (``harness.json``; the next ``run`` tries again);
* ``stopped``: it has a ``config.yaml`` but no metrics and nobody runs it (``run`` resumes it with ``--resume``);
* ``outdated``: only a committed record holds it, and that record lacks part of what the table now measures (see
  :func:`outdated`): reports still read what it has, ``run`` runs it again and ``record`` replaces it;
* ``not started``.
"""

from __future__ import annotations

import functools
import importlib
import json
import os
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from filelock import FileLock, Timeout

from configs import UsageError, write_json_atomic
from configs.run import folder_in_use, lock_held
from experiments.table import RunSpec

# "trained": the run's front door finished but the table's ``after`` step has not run on it yet. In order from
# least to most work left (a plan's total counts a run two tables share with the state that leaves more to do).
STATES = ("done", "running", "failed", "trained", "stopped", "outdated", "not started")
HARNESS_FILE = "harness.json"
LOCK_FILE = "harness.lock"
LOG_FILE = "harness.log"


def run_dir(run_root: str | Path, spec: RunSpec) -> Path:
    return Path(run_root) / spec.chapter / spec.run_id


def record_dir(records: str | Path, spec: RunSpec) -> Path:
    return Path(records) / spec.chapter / spec.run_id


class RunLock:
    """An exclusive, non-blocking lock on a run folder (``filelock``: ``flock`` on POSIX), held until
    :meth:`release` and released by the kernel when the holding process dies, however it dies."""

    def __init__(self, folder: Path) -> None:
        self.path = Path(folder) / LOCK_FILE
        self._lock = FileLock(self.path)

    def acquire(self) -> bool:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._lock.acquire(timeout=0)
        except Timeout:
            return False
        return True

    def release(self) -> None:
        if self._lock.is_locked:
            self._lock.release(force=True)


def is_locked(folder: Path) -> bool:
    """Whether some process holds ``folder``'s harness lock now."""
    return lock_held(Path(folder) / LOCK_FILE)


def read_harness(folder: Path) -> dict[str, Any]:
    try:
        data = json.loads((Path(folder) / HARNESS_FILE).read_text())
        return data if isinstance(data, dict) else {}
    except (OSError, ValueError):
        return {}


def write_harness(folder: Path, **fields: Any) -> dict[str, Any]:
    data = {**read_harness(folder), **fields}
    write_json_atomic(Path(folder) / HARNESS_FILE, data)
    return data


def log_tail(folder: Path, lines: int = 20) -> str:
    path = Path(folder) / LOG_FILE
    try:
        with path.open("rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 16_384))
            text = f.read().decode(errors="replace")
    except OSError:
        return ""
    text = text.replace("\r", "\n")
    return "\n".join([ln for ln in text.splitlines() if ln.strip()][-lines:])


# What a front door's background log says of where the run stands: its last epoch or bucket, or its rollouts.
_PROGRESS = (
    (re.compile(r"^\[memory\] evaluating \(([^)]*)\): (\d+)/(\d+)"), "evaluating {1}/{2} ({0})"),
    (re.compile(r"^\[memory\] epoch (\d+)/(\d+)"), "epoch {0}/{1}"),
    (re.compile(r"^\[lifelong\] bucket (\d+)/(\d+)"), "bucket {0}/{1}"),
    (re.compile(r"^\[memory\] expert demonstrations \(([^)]*)\): (\d+)/(\d+)"), "demonstrations {1}/{2}"),
)


def progress_of(folder: Path) -> str | None:
    """Where a run stands by its ``harness.log`` (``epoch 16/100``, ``bucket 8/10``, ``evaluating 300/1000 (...)``);
    None when the log says nothing of it yet."""
    for line in reversed(log_tail(folder, lines=200).splitlines()):
        for pattern, text in _PROGRESS:
            m = pattern.match(line)
            if m:
                return text.format(*m.groups())
    return None


@dataclass
class RunState:
    """One run's state, where its files are, and how long it took (or has taken so far)."""

    spec: RunSpec
    state: str
    folder: Path
    metrics_path: Path | None
    seconds: float | None
    error: str | None = None

    def metrics(self) -> dict[str, Any] | None:
        """The run's ``metrics.json``, with the table's ``after`` result under ``"after"`` where it has one."""
        if self.metrics_path is None:
            return None
        try:
            metrics = json.loads(self.metrics_path.read_text())
            if self.spec.after_writes:
                metrics["after"] = json.loads((self.metrics_path.parent / self.spec.after_writes).read_text())
            return metrics
        except (OSError, ValueError):
            return None


def run_seconds(folder: Path, metrics: dict[str, Any] | None = None) -> float | None:
    """A finished run's wall time: ``timing.json`` (lifelong), ``metrics.json`` timing (memory), else the
    harness' own measurement."""
    timing = Path(folder) / "timing.json"
    try:
        if timing.is_file():
            return float(json.loads(timing.read_text())["total_seconds"])
    except (OSError, ValueError, KeyError, TypeError):
        pass
    if metrics and isinstance(metrics.get("timing"), dict):
        timing_info = metrics["timing"]
        total = timing_info.get("total_seconds")
        if timing_info.get("resumed") and "processes" not in timing_info:
            return None  # written before runs kept their clock across resumes: the last process's time alone
        if isinstance(total, (int, float)):
            return float(total)
    info = read_harness(folder)
    if info.get("resumed"):  # the harness times one attempt: a resumed run's total is unknown
        return None
    seconds = info.get("seconds")
    return float(seconds) if isinstance(seconds, (int, float)) else None


def after_done(folder: Path, spec: RunSpec) -> bool:
    """Whether the spec's ``after`` step has finished on ``folder`` (always, for a spec without one)."""
    if not spec.after:
        return True
    done = read_harness(folder).get("after_done") or []
    return list(spec.after) in done and (Path(folder) / str(spec.after_writes)).is_file()


def outdated(chapter: str, metrics: dict[str, Any] | None) -> str | None:
    """Why a run's metrics lack part of what the tables measure now (None when they do not): a memory run whose
    preset selects weights by held-out loss, recorded before the final weights (the thesis' protocol) were
    evaluated beside the selected ones."""
    if chapter == "memory" and isinstance(metrics, dict):
        by = (metrics.get("selected") or {}).get("by", "last")
        if by != "last" and not isinstance(metrics.get("final"), dict):
            return f"weights selected by {by} evaluated alone, the final weights not"
    return None


# What the machine decides, not the table: a run's config.yaml holds the values its own machine resolved
# (``trainer.precision: auto`` is bf16-mixed where bfloat16 is native, else 32-true).
MACHINE_KEYS = frozenset({"trainer.accelerator", "trainer.devices", "trainer.num_nodes", "trainer.threads",
                          "trainer.precision"})


def _flat(tree: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(tree, dict):
        return {prefix.rstrip("."): tree}
    return {k: v for key, value in tree.items() for k, v in _flat(value, f"{prefix}{key}.").items()}


@functools.lru_cache(maxsize=512)
def _table_config(module: str, arguments: tuple[str, ...]) -> dict[str, Any]:
    (config,) = importlib.import_module(module).check_arguments(list(arguments))
    return _flat(config)


def config_drift(spec: RunSpec, folder: str | Path) -> list[str]:
    """How the run folder's ``config.yaml`` differs from the config the table's command builds today: one
    ``key: its value (the table's: value)`` per key both hold with different values, machine keys aside
    (:data:`MACHINE_KEYS`); a key only one side has (added or dropped since) is not a difference. Empty where the
    folder has no config or it cannot be read (the run's own command says why when it resumes); one line saying so
    where the table's command is refused now. Nothing for a run no table's command made (``lifelong.report``'s
    ad-hoc rows have no arguments)."""
    if not spec.arguments:
        return []
    try:
        have = _flat(yaml.safe_load((Path(folder) / "config.yaml").read_text()) or {})
    except (OSError, yaml.YAMLError):
        return []
    try:
        want = _table_config(spec.module, tuple(spec.arguments))
    except UsageError as err:  # status and report still show the run; `run` refuses the command itself
        return [f"the table's command is refused now ({err})"]
    return [f"{k}: {have[k]!r} (the table's: {want[k]!r})" for k in sorted(have.keys() & want.keys() - MACHINE_KEYS)
            if have[k] != want[k]]


def state_of(spec: RunSpec, run_root: str | Path, records: str | Path | None) -> RunState:
    folder = run_dir(run_root, spec)
    trained = (folder / "metrics.json").is_file()
    if trained and after_done(folder, spec):
        return RunState(spec, "done", folder, folder / "metrics.json", run_seconds(folder, read_metrics(folder)))
    stale: RunState | None = None
    if records is not None:
        rec = record_dir(records, spec)
        if (rec / "metrics.json").is_file() and after_done(rec, spec):
            metrics = read_metrics(rec)
            why = outdated(spec.chapter, metrics)
            if why is None:
                return RunState(spec, "done", rec, rec / "metrics.json", run_seconds(rec, metrics))
            stale = RunState(spec, "outdated", rec, rec / "metrics.json", run_seconds(rec, metrics),
                             error=f"its record is outdated: {why}")
    by_harness = is_locked(folder)
    if by_harness or folder_in_use(folder):  # started by hand: its folder's last harness attempt is not its clock
        started = read_harness(folder).get("started") if by_harness else None
        elapsed = time.time() - started if isinstance(started, (int, float)) else None
        return RunState(spec, "running", folder, None, elapsed)
    info = read_harness(folder)
    if trained and info.get("state") != "failed":
        return RunState(spec, "trained", folder, None, None)
    if info.get("state") == "failed":
        return RunState(spec, "failed", folder, None, None, error=info.get("error") or log_tail(folder))
    if (folder / "config.yaml").is_file():
        return RunState(spec, "stopped", folder, None, None)
    return stale or RunState(spec, "not started", folder, None, None)


def read_metrics(folder: str | Path) -> dict[str, Any] | None:
    """A run or record folder's ``metrics.json``; None where there is none, or it cannot be read."""
    try:
        return json.loads((Path(folder) / "metrics.json").read_text())
    except (OSError, ValueError):
        return None
