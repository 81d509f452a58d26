"""Where ``--resume`` continues from when files of the run folder are damaged; shared by both front doors.

:func:`plan_resume` reads the saved config and walks the resume points newest first (``last.ckpt``,
``last.prev.ckpt``, then what the chapter adds: lifelong's ``bucket-XX.ckpt``). A point is usable when it reads and
every file it needs (a chapter hook: strategy state, memory's ``best.ckpt``) is there and whole. Other files the run
will read (a second hook: generator training checkpoints, replay chunks) are checked too.

:func:`resume_point` then returns ``last.ckpt`` when nothing is damaged, and otherwise refuses in one line naming the
damaged file and what to do. With ``from_previous`` it falls back instead: the damaged files, and the points newer
than the usable one, go to ``set-aside/`` (kept, never deleted), ``config.yaml`` is restored from the copy every
checkpoint carries, and the usable point becomes ``last.ckpt``. What a damaged file held is then redone by the run
itself, from seeded state, to the same results.
"""

from __future__ import annotations

import os
import shlex
import shutil
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from configs.integrity import DamagedFileError, file_problem, read_torch
from configs.run import LAST, RunFolder, link_atomic

SET_ASIDE = "set-aside"
CONFIG_KEY = "run_config"  # the checkpoint key of the saved config (callbacks.checkpoint.SavedConfig writes it)

Checkpoint = Mapping[str, Any]
# (saved config, a checkpoint, the newest readable checkpoint) -> the files that resuming from the checkpoint reads
Needs = Callable[[Mapping[str, Any], Checkpoint, Checkpoint], Iterable[Path]]
# saved config -> other files the resumed run reads
Scan = Callable[[Mapping[str, Any]], Iterable[Path]]


def describe_checkpoint(ckpt: Checkpoint) -> str:
    """Where a checkpoint stands, for messages: ``after epoch 3, step 42``."""
    return f"after epoch {int(ckpt.get('epoch', -1)) + 1}, step {int(ckpt.get('global_step', 0))}"


@dataclass
class ResumePoint:
    """A checkpoint ``--resume`` could continue from, and why it cannot (``problem``; None: it can)."""

    path: Path
    ckpt: Checkpoint | None = None
    problem: str | None = None
    lacks: Path | None = None  # the needed file that is gone or damaged


@dataclass
class ResumePlan:
    """What :func:`plan_resume` found.

    Attributes:
        run: the run folder.
        config: the saved config (config.yaml's, or the checkpoint's copy when config.yaml is damaged); None when
            neither can be read.
        points: the resume points looked at, newest first, up to the usable one.
        usable: the usable point, or None.
        damaged: every damaged file found, with what is wrong with it (the most telling first).
        describe: where a checkpoint stands, for messages.
    """

    run: RunFolder
    config: dict[str, Any] | None = None
    points: list[ResumePoint] = field(default_factory=list)
    usable: ResumePoint | None = None
    damaged: dict[Path, str] = field(default_factory=dict)
    describe: Callable[[Checkpoint], str] = describe_checkpoint

    def rel(self, path: Path) -> str:
        return os.path.relpath(path, self.run.path)

    def label(self, point: ResumePoint) -> str:
        if point.ckpt is None:
            return self.rel(point.path)
        return f"{self.rel(point.path)} ({self.describe(point.ckpt)})"

    @property
    def falls_back(self) -> bool:
        """The usable point is an earlier one than ``last.ckpt``."""
        return self.usable is not None and self.usable.path != self.run.checkpoints / LAST

    @property
    def recoverable(self) -> bool:
        """A fall-back exists: the config is known and a point is usable (or there is none yet to resume from)."""
        return self.config is not None and (self.usable is not None or not self.points)

    def set_aside(self) -> list[Path]:
        """What a fall-back moves out of the way: every damaged file and every point newer than the usable one."""
        newer = self.points[: self.points.index(self.usable)] if self.usable is not None else []
        return [*self.damaged, *(p.path for p in newer if p.path not in self.damaged)]

    def what_to_do(self, command: str) -> str:
        """The second half of the refusal: what ``--from-previous`` would do, or to start over."""
        if self.config is None:
            return "no checkpoint of the run holds a copy of its config; start over with a new --run-dir"
        if not self.recoverable:
            first = next(iter(self.damaged))
            same = [self.rel(p.path) for p in self.points if p.lacks == first]
            why = [f"{self.rel(p.path)} {p.problem}" for p in self.points if p.problem and p.lacks not in (None, first)]
            if same:
                why.insert(0, f"{' and '.join(same)} {'needs' if len(same) == 1 else 'need'} it")
            why += [f"{self.rel(p.path)} {p.problem}" for p in self.points if p.problem and p.lacks is None
                    and p.path not in self.damaged]
            because = f" ({'; '.join(why)})" if why else ""
            return f"no resume point of the run does without it{because}; start over with a new --run-dir"
        steps = []
        if self.run.config_path in self.damaged:
            steps.append(f"restore config.yaml from {self.rel(self.usable.path)}")
        if self.falls_back:
            steps.append(f"continue from {self.label(self.usable)}")
        points = {p.path for p in self.points}
        if any(p != self.run.config_path and p not in points and p.exists() for p in self.damaged):
            steps.append("redo what the damaged files held (seeded: the same results)")
        return (f"rerun with {command} --resume {shlex.quote(str(self.run.path))} --from-previous to "
                f"{' and '.join(steps) or 'continue'}, "
                "or start over with a new --run-dir")

    def refusal(self, command: str) -> DamagedFileError:
        """The one-line error naming the first damaged file (and how many more there are) and what to do."""
        first, *more = self.damaged
        reason = self.damaged[first] + (f"; also damaged: {', '.join(self.rel(p) for p in more)}" if more else "")
        return DamagedFileError(f"{self.rel(first)} of run folder {self.run.path}", reason,
                                advice=self.what_to_do(command))


def plan_resume(run: RunFolder, *, earlier: Sequence[Path] = (), needs: Needs | None = None, scan: Scan | None = None,
                describe: Callable[[Checkpoint], str] = describe_checkpoint) -> ResumePlan:
    """Look over a run folder for ``--resume``, changing nothing in it (see the module docstring).

    Args:
        run: the run folder.
        earlier: resume points older than ``last.prev.ckpt``, newest first (lifelong: ``bucket-XX.ckpt``).
        needs: the files resuming from a checkpoint reads (None: only the checkpoint).
        scan: other files the resumed run reads (None: none).
        describe: where a checkpoint stands, for messages.
    """
    plan = ResumePlan(run=run, describe=describe)
    try:
        plan.config = run.load_config()
    except DamagedFileError as err:
        plan.damaged[run.config_path] = err.reason
    last, previous = run.checkpoints / LAST, run.previous_checkpoint
    if not last.is_file() and previous.is_file():
        # last.ckpt gets a second name before a new one replaces it, so it is never missing beside last.prev.ckpt
        plan.damaged[last] = "missing, while last.prev.ckpt is there"
    # a run killed before its first last.ckpt starts from the first epoch again, even beside a bucket-XX.ckpt
    paths = [last, previous, *earlier] if last.is_file() or previous.is_file() else []
    checked: dict[Path, str | None] = {}

    def problem_of(path: Path) -> str | None:
        # a needed file that is gone counts as damage too: resuming without it would fail, or start over in place
        if path not in checked:
            checked[path] = file_problem(path)
            if checked[path]:
                plan.damaged[path] = checked[path]
        return checked[path]

    newest: Checkpoint | None = None
    for path in dict.fromkeys(p for p in paths if p.is_file()):
        point = ResumePoint(path)
        plan.points.append(point)
        try:
            point.ckpt = read_torch(path)
        except DamagedFileError as err:
            point.problem = plan.damaged[path] = err.reason
            continue
        if not isinstance(point.ckpt, Mapping) or "state_dict" not in point.ckpt or "loops" not in point.ckpt:
            point.problem = plan.damaged[path] = "a torch file, but not a Lightning training checkpoint"
            point.ckpt = None
            continue
        newest = newest or point.ckpt
        if plan.config is None:
            saved = point.ckpt.get(CONFIG_KEY)
            if not isinstance(saved, Mapping):
                point.problem = "holds no copy of the config"
                continue
            plan.config = dict(saved)
        for need in map(Path, needs(plan.config, point.ckpt, newest) if needs else ()):
            problem = problem_of(need)
            if problem:
                point.lacks = need
                point.problem = f"needs {plan.rel(need)}, which is {'gone' if problem == 'missing' else 'damaged'}"
                break
        if point.problem is None:
            plan.usable = point
            break
    if plan.config is not None and scan is not None:
        for path in scan(plan.config):
            problem_of(Path(path))
    return plan


def _move_aside(run: RunFolder, path: Path) -> None:
    dest = run.path / SET_ASIDE / path.relative_to(run.path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    if dest.is_dir():
        shutil.rmtree(dest)
    os.replace(path, dest)


def resume_point(run: RunFolder, *, from_previous: bool, command: str, earlier: Sequence[Path] = (),
                 needs: Needs | None = None, scan: Scan | None = None,
                 describe: Callable[[Checkpoint], str] = describe_checkpoint) -> tuple[dict[str, Any], Path | None]:
    """The saved config of ``run`` and the checkpoint to resume it from (None: none yet, start at the first epoch).

    Args:
        run: the run folder.
        from_previous: when files are damaged, fall back on the newest usable point (else refuse).
        command: the front door (``python -m lifelong.fit``), for the advice in the refusal.
        earlier, needs, scan, describe: as :func:`plan_resume`.

    Raises:
        DamagedFileError: a file is damaged and ``from_previous`` is off, or nothing can be fallen back on; the
            message names the file and what to do.
    """
    plan = plan_resume(run, earlier=earlier, needs=needs, scan=scan, describe=describe)
    if not plan.damaged:
        if from_previous:
            print(f"[resume] {run.path}: nothing is damaged; resuming from {LAST} as usual", file=sys.stderr)
        return plan.config, plan.usable.path if plan.usable else None
    if not from_previous or not plan.recoverable:
        raise plan.refusal(command)
    moved = [plan.rel(p) for p in plan.set_aside() if p.exists()]
    for path in plan.set_aside():
        if path.exists():
            _move_aside(run, path)
    restored = run.config_path in plan.damaged
    if restored:
        run.save_config(plan.config)
    if plan.falls_back:
        link_atomic(plan.usable.path, run.checkpoints / LAST)
    source = plan.label(plan.usable) if plan.usable else "the first epoch (there is no checkpoint yet)"
    print(f"[resume] {run.path}: moved {', '.join(moved) or 'nothing'} to {SET_ASIDE}/"
          f"{'; restored config.yaml from ' + plan.rel(plan.usable.path) if restored else ''}; "
          f"continuing from {source}", file=sys.stderr)
    return plan.config, run.checkpoints / LAST if plan.usable else None
