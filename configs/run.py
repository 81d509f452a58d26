"""The run folder: one place per experiment for the resolved config, checkpoints, logs and metrics.

Layout::

    RUN_DIR/
      config.yaml        the resolved config (every preset layer and override applied), sealed by its last line
      checkpoints/       last.ckpt (resume point), last.prev.ckpt (the one before it), per-bucket or best checkpoints
      logs/              Lightning loggers (CSV always, TensorBoard when installed)
      metrics.json       final metrics, written atomically
      *.csv, *.png       tables and plots written by callbacks
      run.lock           held by the process that trains or evaluates the run (two at once would mix their files)
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import shlex
import shutil
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import yaml
from filelock import FileLock, Timeout

from configs.errors import ConfigError, UsageError
from configs.integrity import CONFIG_HEADER, DamagedFileError, config_problem, seal_config_text, unsealed_config_problem


@contextlib.contextmanager
def atomic_file(path: str | Path, mode: str = "wb", *, before_replace: Callable[[], None] | None = None,
                final_path: Callable[[], str | Path] | None = None):
    """Open a new file that appears at ``path`` whole or not at all: the project's one atomic file writer.

    It writes a temporary file beside ``path``; on a clean exit it is flushed, fsynced and renamed onto ``path``
    (``before_replace`` runs just before the rename); on an error it is deleted and ``path`` is left as it was.
    ``final_path``, asked after the body, names the file instead of ``path`` (a content-addressed file whose name
    holds the hash of what was written; it must be in ``path``'s folder).

    Examples:
        >>> with atomic_file("out/metrics.json", "w") as f:  # doctest: +SKIP
        ...     json.dump({"success": 0.8}, f)
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode, **({} if "b" in mode else {"newline": ""})) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        if final_path is not None:
            path = Path(final_path())
        if before_replace is not None:
            before_replace()
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def fsync_dir(path: str | Path) -> None:
    """Make a folder's entries (renames, new files) durable; a no-op where folders cannot be opened."""
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def replace_dir(src: str | Path, dst: str | Path) -> None:
    """Move folder ``src`` to ``dst``, replacing an existing ``dst`` (moved aside first, then deleted).

    A reader sees the old folder, no folder for a moment, or the new one, never a mix. Where another writer puts a
    ``dst`` in place in between, that one is moved aside in turn.
    """
    src, dst = Path(src), Path(dst)
    old: list[Path] = []
    for _ in range(3):
        if dst.exists():
            aside = dst.with_name(f".{dst.name}.old-{os.getpid()}-{time.monotonic_ns()}")
            with contextlib.suppress(FileNotFoundError):
                os.rename(dst, aside)
                old.append(aside)
        try:
            os.rename(src, dst)
            break
        except OSError:
            if not dst.exists():
                raise
    else:
        raise OSError(f"could not move {src} to {dst}: other writers keep replacing it")
    fsync_dir(dst.parent)
    for aside in old:
        shutil.rmtree(aside, ignore_errors=True)


@contextlib.contextmanager
def atomic_folder(path: str | Path):
    """Build a folder that appears at ``path`` whole or not at all: the one atomic folder writer.

    Yields a temporary folder beside ``path``; on a clean exit it replaces ``path`` (:func:`replace_dir`); on an
    error it is deleted and ``path`` is left as it was. Write the folder's files inside the block.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp"))
    os.chmod(tmp, 0o755)  # a folder like any other once in place (mkdtemp makes it private)
    try:
        yield tmp
        fsync_dir(tmp)
        replace_dir(tmp, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def write_json_atomic(path: str | Path, data: Any) -> None:
    """Write JSON so that a reader never sees a half-written file (:func:`atomic_file`); a NaN or an infinity (the
    interval of one seed) is written as ``null``, as standard JSON has neither."""
    text = json.dumps(finite_json(data), indent=2, sort_keys=True, default=float, allow_nan=False)
    with atomic_file(path, "w") as f:
        f.write(text)


def finite_json(data: Any) -> Any:
    """``data`` with every NaN or infinity (the interval of one seed) as None, NumPy and torch scalars as numbers:
    what standard JSON can hold."""
    if isinstance(data, float):
        return data if math.isfinite(data) else None
    if isinstance(data, dict):
        return {k: finite_json(v) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [finite_json(v) for v in data]
    if hasattr(data, "item") and getattr(data, "ndim", None) == 0:
        return finite_json(data.item())
    return data


LAST, PREVIOUS = "last.ckpt", "last.prev.ckpt"


def link_atomic(path: str | Path, name: str | Path) -> None:
    """Give ``path`` the second name ``name`` (a hard link, or a copy where links are not supported), atomically:
    ``name`` is always either what it was or a complete second name of ``path``."""
    path, name = Path(path), Path(name)
    tmp = name.with_name(f".{name.name}.tmp")
    tmp.unlink(missing_ok=True)
    try:
        os.link(path, tmp)
    except OSError:
        shutil.copyfile(path, tmp)
    os.replace(tmp, name)


def make_dir(path: str | Path, *, what: str = "folder") -> Path:
    """``mkdir -p`` that names the folder and the reason when it cannot be made (a read-only or missing parent).

    Raises:
        UsageError: e.g. ``cannot make the run folder '/proc/x': No such file or directory``.
    """
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UsageError(f"cannot make the {what} {str(path)!r}: {err.strerror or err}") from None
    return path


# The run folders this process holds: their locks stay held until release_folders() (the end of a front door's
# command) or the process' end, however it ends (the kernel releases an flock with the process).
_HELD: dict[Path, FileLock] = {}


def hold_folder(path: str | Path) -> None:
    """Hold ``path/run.lock`` for this process (again is a no-op), so that no other process trains, resumes or
    evaluates the same run folder at the same time.

    Raises:
        UsageError: another process holds it.
    """
    key = Path(path).resolve()
    if key in _HELD or _other_rank():
        return
    lock = FileLock(key / RunFolder.LOCK)
    try:  # a moment's grace: `experiments status` may be trying the lock just now (folder_in_use)
        lock.acquire(timeout=2, poll_interval=0.1)
    except Timeout:
        raise UsageError(f"run folder {str(path)!r} is in use by another process (it holds {RunFolder.LOCK}): wait "
                         "for it to end, or stop it first") from None
    _HELD[key] = lock


def _other_rank() -> bool:
    """A DDP rank other than the first: it shares the first rank's run folder (which holds the lock)."""
    return any(os.environ.get(k, "0") != "0" for k in ("RANK", "LOCAL_RANK", "NODE_RANK", "SLURM_PROCID"))


def release_folders() -> None:
    """Release every run folder this process holds (:func:`hold_folder`)."""
    while _HELD:
        _, lock = _HELD.popitem()
        lock.release(force=True)


def folder_in_use(path: str | Path) -> bool:
    """Whether a process (this one included) holds the run folder now (:func:`hold_folder`)."""
    key = Path(path).resolve()
    return key in _HELD or lock_held(key / RunFolder.LOCK)


def lock_held(path: str | Path) -> bool:
    """Whether some process holds the lock file ``path`` now (tried without waiting, and let go at once)."""
    if not Path(path).exists():
        return False
    lock = FileLock(path)
    try:
        lock.acquire(timeout=0)
    except Timeout:
        return True
    lock.release(force=True)
    return False


class RunFolder:
    """A run folder on disk.

    Args:
        path: the folder.

    Examples:
        >>> run = RunFolder.create(None, prefix="tdgr-cw10")  # doctest: +SKIP
        >>> run.save_config({"seed": 1})  # doctest: +SKIP
    """

    CONFIG = "config.yaml"
    LOCK = "run.lock"

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    @property
    def config_path(self) -> Path:
        return self.path / self.CONFIG

    @property
    def checkpoints(self) -> Path:
        return self.path / "checkpoints"

    @property
    def logs(self) -> Path:
        return self.path / "logs"

    @property
    def metrics_path(self) -> Path:
        return self.path / "metrics.json"

    @classmethod
    def create(
        cls, path: str | Path | None, *, prefix: str, root: str | Path = "runs", subfolders: bool = True
    ) -> RunFolder:
        """Make a new run folder.

        Args:
            path: where to put it; ``None`` picks ``root/prefix-YYYYmmdd-HHMMSS``.
            prefix: name stem used when ``path`` is ``None``.
            root: parent folder used when ``path`` is ``None``.
            subfolders: make ``checkpoints/`` and ``logs/``; ``False`` for a folder that only groups runs
                (several seeds, each in a run folder of its own).

        Raises:
            UsageError: ``path`` already holds a run (use ``--resume`` for that), or another process holds it.
        """
        if path is None:
            stamp = time.strftime("%Y%m%d-%H%M%S")
            path = Path(root) / f"{prefix}-{stamp}"
            n = 1
            while path.exists():
                n += 1
                path = Path(root) / f"{prefix}-{stamp}-{n}"
        run = cls(path)
        run._refuse_a_run()
        make_dir(run.path, what="run folder")
        hold_folder(run.path)
        run._refuse_a_run()  # another process may have made one between the first look and the lock
        if subfolders:
            run.checkpoints.mkdir(exist_ok=True)
            run.logs.mkdir(exist_ok=True)
        return run

    def _refuse_a_run(self) -> None:
        if self.config_path.exists():
            raise UsageError(f"run folder {str(self.path)!r} already holds a run; pass --resume "
                             f"{shlex.quote(str(self.path))} to continue it")

    @classmethod
    def existing(cls, path: str | Path, *, action: str = "open") -> RunFolder:
        """An existing run folder, to read: nothing is written to it (``action`` names the use in the error).

        Raises:
            UsageError: the folder does not exist or holds no ``config.yaml``.
        """
        run = cls(path)
        if not run.config_path.is_file():
            raise UsageError(f"cannot {action} {str(run.path)!r}: no {cls.CONFIG} there (is it a run folder?)")
        return run

    @classmethod
    def open(cls, path: str | Path, *, chapter: str | None = None) -> RunFolder:
        """Reopen an existing run folder for ``--resume`` (its ``checkpoints/`` and ``logs/`` made if missing);
        with ``chapter``, refuse one of the other chapter first (:meth:`check_chapter`).

        Raises:
            UsageError: the folder does not exist, holds no ``config.yaml``, is the other chapter's, or another
                process holds it (:func:`hold_folder`).
        """
        run = cls.existing(path, action="resume")
        if chapter is not None:
            run.check_chapter(chapter)
        hold_folder(run.path)
        run.checkpoints.mkdir(exist_ok=True)
        run.logs.mkdir(exist_ok=True)
        return run

    def save_config(self, config: dict[str, Any]) -> None:
        """Write the resolved config (atomically), sealed with the SHA-256 of its text on the last line."""
        with atomic_file(self.config_path, "w") as f:
            f.write(seal_config_text(self.config_text(config)))

    @staticmethod
    def config_text(config: dict[str, Any]) -> str:
        """The YAML ``config.yaml`` holds for ``config`` (without its seal): what ``--print-config`` shows."""
        return yaml.safe_dump(config, sort_keys=False)

    def chapter(self) -> str | None:
        """``memory`` or ``lifelong``, by the keys of its config; None where it cannot tell (a damaged config, which
        is reported where it is read)."""
        try:
            keys = set(self.load_config())
        except (DamagedFileError, OSError, ValueError, TypeError):
            return None
        return "memory" if {"task", "method"} <= keys else "lifelong" if {"benchmark", "strategies"} <= keys else None

    def check_chapter(self, chapter: str) -> RunFolder:
        """Refuse a run folder of the other chapter, naming the command that made it.

        Raises:
            UsageError: e.g. ``'runs/m1' is a memory.fit run folder (python -m memory.fit --resume ...), not a
                lifelong one``.
        """
        found = self.chapter()
        if found is not None and found != chapter:
            command = {"memory": "memory.fit", "lifelong": "lifelong.fit"}[found]
            raise UsageError(f"{str(self.path)!r} is a {command} run folder (python -m {command} --resume "
                             f"{shlex.quote(str(self.path))}), not a {chapter} one")
        return self

    def load_config(self) -> dict[str, Any]:
        """Read the resolved config back.

        Raises:
            DamagedFileError: the text does not match its seal, or (an unsealed file of an older run) does not parse.
        """
        from configs.compose import load_yaml

        text = self.config_path.read_text(errors="replace")
        problem = config_problem(text) or (None if text.startswith(CONFIG_HEADER) else unsealed_config_problem(text))
        if problem:
            raise DamagedFileError(self.config_path, problem)
        return load_yaml(self.config_path)

    def last_checkpoint(self) -> Path | None:
        """The checkpoint to resume from, or ``None`` if the run was killed before its first one."""
        last = self.checkpoints / LAST
        return last if last.is_file() else None

    @property
    def previous_checkpoint(self) -> Path:
        """Where the ``last.ckpt`` before the current one is kept (a fall-back when the current one is damaged)."""
        return self.checkpoints / PREVIOUS

    def write_metrics(self, metrics: dict[str, Any]) -> None:
        """Write ``metrics.json`` atomically."""
        write_json_atomic(self.metrics_path, metrics)


def compact_csv(path: str | Path) -> int:
    """Drop the rows of ``metrics.csv`` that a resumed run wrote again; returns how many were dropped.

    A row is written again when a later row logs the same columns at the same step: the learner's epoch that a kill
    cut off and the resume redid, or a generator's steps past its last checkpoint. The later row's values take the
    place of the first, so the file reads as the uninterrupted run's, also where a resume went back past rows it
    did not redo (``--from-previous`` behind a side model's newer checkpoint). Every writer here logs a step once
    per set of columns (the learner and the evaluations at the trainer's global step, the side models at their own
    step counts).
    """
    import csv

    path = Path(path)
    if not path.is_file():
        return 0
    with path.open(newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        rows = list(reader)
    if header is None or "step" not in header:
        return 0
    step = header.index("step")

    def identity(row: list[str]) -> tuple[str, tuple[int, ...]]:
        return row[step] if step < len(row) else "", tuple(i for i, v in enumerate(row) if v != "" and i != step)

    last = {identity(row): row for row in rows}  # the values a row's identity ends with
    kept, placed = [], set()
    for row in rows:  # ... at the place where that identity first appears
        key = identity(row)
        if key not in placed:
            placed.add(key)
            kept.append(last[key])
    if len(kept) == len(rows):
        return 0
    with atomic_file(path, "w") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        writer.writerows(kept)
    return len(rows) - len(kept)


def _drop_torn_row(path: Path) -> None:
    """Cut a last row that a kill left half-written (the file does not end with a newline)."""
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        with path.open("r+b") as f:
            f.truncate(data.rfind(b"\n") + 1)


def _appending_csv_logger(save_dir: str, name: str, version: str):
    """A Lightning CSV logger that keeps the rows already on disk (Lightning's deletes ``metrics.csv`` on start).

    A resumed run appends to the rows of the run it continues; the rows it writes again (an epoch that the kill cut
    off and the resume redid) are dropped when the run's training ends (``compact_csv``).
    """
    import csv

    from lightning.pytorch.loggers import CSVLogger
    from lightning.pytorch.loggers.csv_logs import ExperimentWriter

    class AppendingWriter(ExperimentWriter):
        def _check_log_dir_exists(self) -> None:
            if self._fs.isfile(self.metrics_file_path):
                _drop_torn_row(Path(self.metrics_file_path))
                with self._fs.open(self.metrics_file_path, "r", newline="") as f:
                    header = next(csv.reader(f), [])
                self.metrics_keys = sorted(header)

    class AppendingCSVLogger(CSVLogger):
        @property
        def experiment(self) -> ExperimentWriter:
            if self._experiment is None:
                self._fs.makedirs(self.root_dir, exist_ok=True)
                self._experiment = AppendingWriter(log_dir=self.log_dir)
            return self._experiment

        def finalize(self, status: str) -> None:
            super().finalize(status)
            if status == "success" and self._experiment is not None:
                compact_csv(self._experiment.metrics_file_path)

    return AppendingCSVLogger(save_dir=save_dir, name=name, version=version)


LOGGERS: tuple[str, ...] = ("csv", "tensorboard", "wandb", "mlflow")
DEFAULT_LOGGERS: tuple[str, ...] = ("csv", "tensorboard")
# What each logger needs installed (the csv logger needs nothing).
_LOGGER_PACKAGES = {"tensorboard": "tensorboard", "wandb": "wandb", "mlflow": "mlflow"}


def check_loggers(names: Sequence[str] | None) -> tuple[str, ...] | None:
    """The names of a ``loggers`` config key, validated (None: the default set).

    Raises:
        ConfigError: an unknown name (naming it and the accepted ones), or one whose package is not installed.
    """
    if names is None:
        return None
    if isinstance(names, str):
        names = [names]
    import importlib.util

    out = []
    for name in names:
        if name not in LOGGERS:
            raise ConfigError(f"logger {name!r} is not one of {', '.join(LOGGERS)}")
        package = _LOGGER_PACKAGES.get(name)
        if package is not None and importlib.util.find_spec(package) is None:
            raise ConfigError(f"logger {name!r} needs the {package!r} package: pip install {package}")
        if name == "wandb" and not _wandb_can_log():
            raise ConfigError("logger 'wandb' needs a W&B login (`wandb login`, or WANDB_API_KEY), or "
                              "WANDB_MODE=offline to log into the run folder only")
        if name not in out:
            out.append(name)
    return tuple(out)


def _wandb_can_log() -> bool:
    """Whether W&B can log without asking for a key: offline or disabled, a key in the environment, or a login
    (``wandb login`` writes the key into ``~/.netrc``, or the file ``NETRC`` names, for the W&B host)."""
    import netrc
    from urllib.parse import urlparse

    if os.environ.get("WANDB_MODE", "").lower() in {"offline", "disabled", "dryrun"} or os.environ.get(
            "WANDB_API_KEY"):
        return True
    host = urlparse(os.environ.get("WANDB_BASE_URL", "https://api.wandb.ai")).hostname or "api.wandb.ai"
    try:
        return netrc.netrc(os.environ.get("NETRC")).authenticators(host) is not None
    except (OSError, netrc.NetrcParseError):
        return False


def _run_key(run: RunFolder, name: str, make: Callable[[], str]) -> str:
    """An id kept in the run folder (``logs/<name>``), made once, so a resumed run logs into the same remote run."""
    path = run.logs / name
    if path.is_file():
        return path.read_text().strip()
    value = make()
    with atomic_file(path, "w") as f:
        f.write(value + "\n")
    return value


def make_loggers(run: RunFolder, names: Sequence[str] | None = None, *, project: str = "longhorizon") -> list:
    """Lightning loggers writing into ``run.logs``.

    Args:
        run: the run folder.
        names: of :data:`LOGGERS`; None: CSV always and TensorBoard when it is installed. A named logger whose
            package is missing is refused (naming what to install).
        project: the W&B project and MLflow experiment (``WANDB_PROJECT`` / ``MLFLOW_EXPERIMENT_NAME`` win).

    The same folders are reused on resume and the CSV rows of the interrupted run are kept: logs of a resumed run
    continue where they stopped. W&B and MLflow log into the same remote run after a resume, through an id kept in
    ``logs/wandb-id`` / ``logs/mlflow-run-id``. W&B follows its own environment (``WANDB_MODE=offline`` writes
    under ``logs/wandb`` only); MLflow logs to ``MLFLOW_TRACKING_URI``, by default a file store in ``logs/mlruns``.

    Raises:
        ConfigError: an unknown logger, or a named one that is not installed.
    """
    import importlib.util

    explicit = check_loggers(names)
    chosen = explicit if explicit is not None else DEFAULT_LOGGERS
    loggers: list = []
    for name in chosen:
        package = _LOGGER_PACKAGES.get(name)
        if explicit is None and package is not None and importlib.util.find_spec(package) is None:
            continue  # the default set takes TensorBoard only where it is installed
        if name == "csv":
            loggers.append(_appending_csv_logger(str(run.path), "logs", "csv"))
        elif name == "tensorboard":
            from lightning.pytorch.loggers import TensorBoardLogger

            loggers.append(TensorBoardLogger(save_dir=str(run.path), name="logs", version="tensorboard"))
        elif name == "wandb":
            import secrets

            from lightning.pytorch.loggers import WandbLogger

            run_id = _run_key(run, "wandb-id", lambda: secrets.token_hex(8))
            loggers.append(WandbLogger(project=os.environ.get("WANDB_PROJECT", project), name=run.path.name,
                                       id=run_id, resume="allow", save_dir=str(run.logs)))
        elif name == "mlflow":
            from lightning.pytorch.loggers import MLFlowLogger

            uri = os.environ.get("MLFLOW_TRACKING_URI")
            if uri is None:  # a file store in the run folder: MLflow 3 serves it only when asked to
                uri = (run.logs / "mlruns").resolve().as_uri()
                os.environ.setdefault("MLFLOW_ALLOW_FILE_STORE", "true")
            stored = run.logs / "mlflow-run-id"
            logger = MLFlowLogger(experiment_name=os.environ.get("MLFLOW_EXPERIMENT_NAME", project),
                                  run_name=run.path.name, tracking_uri=uri,
                                  run_id=stored.read_text().strip() if stored.is_file() else None)
            _run_key(run, "mlflow-run-id", lambda logger=logger: logger.run_id)
            loggers.append(logger)
    return loggers


# Known-harmless library notices that would bury a run's own output (warnings matched by message).
QUIET_WARNINGS: tuple[str, ...] = (
    r".*overridden `transfer_batch_to_device`.*",
    r".*isinstance\(treespec, LeafSpec\).*",
    r".*`weights_only` was not set.*",
    r".*all_gather is deprecated.*",
    r".*smaller than the logging interval.*",
    r".*litlogger.*",
    r"Checkpoint directory .* exists and is not empty",  # every --resume: the run folder's own checkpoints
)


# Known-harmless library log lines, by logger: Lightning's advertisement for its cloud logger, its note on every
# checkpoint that ``weights_only`` defaulted to False (our checkpoints hold callback state on purpose), and
# TorchRL's line for every replay buffer it allocates.
QUIET_LOG_LINES: dict[str, tuple[str, ...]] = {
    "lightning.pytorch.utilities.rank_zero": ("litlogger",),
    "lightning.fabric.utilities.rank_zero": ("litlogger",),
    "lightning.pytorch.trainer.connectors.checkpoint_connector": ("`weights_only` was not set",),
    "torchrl": ("Initialized LazyTensorStorage", "Initialized LazyMemmapStorage"),
}


class ProgressLines:
    """A counter for a background log, in place of a progress bar: a plain line at every tenth of ``total``."""

    def __init__(self, total: int, desc: str, *, prefix: str = "[memory]", stream: Any = None) -> None:
        self.total, self.desc, self.prefix = total, desc, prefix
        self.stream = stream
        self.done, self.started = 0, time.time()
        self._step = max(1, -(-total // 10))  # a tenth, rounded up
        self._next = self._step

    def update(self, n: int = 1) -> None:
        self.done += n
        if self.done >= self._next or self.done >= self.total:
            print(f"{self.prefix} {self.desc}: {self.done}/{self.total}, {time.time() - self.started:.0f} s",
                  file=self.stream or sys.stderr, flush=True)
            self._next = (self.done // self._step + 1) * self._step

    def close(self) -> None:
        pass


def progress_meter(total: int, desc: str, unit: str, progress: bool | str) -> Any:
    """What counts a long loop: a tqdm bar (``progress`` True), plain lines at every tenth (``"lines"``, for a
    background log) or nothing (False: None)."""
    if progress == "lines":
        return ProgressLines(total, desc)
    if progress:
        from tqdm.auto import tqdm

        return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True)
    return None


class _DropLines(logging.Filter):
    """Drops log records whose message contains one of ``fragments``."""

    def __init__(self, fragments: tuple[str, ...]):
        super().__init__()
        self.fragments = fragments

    def filter(self, record: logging.LogRecord) -> bool:
        message = str(record.getMessage())
        return not any(f in message for f in self.fragments)


NESTED_TRAINER_WARNINGS = (".*(does not have many workers|number of training batches|is an invalid value|GPU available"
                           "|TPU available|HPU available|LightningModule.log|already configured"
                           "|Checkpoint directory).*")


@contextlib.contextmanager
def quiet_nested_trainer():
    """Silence a nested Trainer's start-up notices (GPU/TPU available, tips), e.g. a generator's inside a run, which
    once per bucket would drown the run's own output, and the warnings about its data and logging that do not apply
    to a fixed-step side model (few workers, one epoch, no logger); other warnings and errors still print."""
    names = ("lightning.pytorch", "lightning.fabric", "lightning", "lightning.pytorch.utilities.rank_zero")
    loggers = [logging.getLogger(n) for n in names]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.WARNING)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=NESTED_TRAINER_WARNINGS)
            yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


def quiet_library_notices() -> None:
    """Silence :data:`QUIET_WARNINGS` and :data:`QUIET_LOG_LINES`; the front doors call it once at start.

    Lightning's own useful lines (accelerator found, checkpoint restored) still print.
    """
    for pattern in QUIET_WARNINGS:
        warnings.filterwarnings("ignore", message=pattern)
    for name, fragments in QUIET_LOG_LINES.items():
        log = logging.getLogger(name)
        if not any(isinstance(f, _DropLines) for f in log.filters):
            log.addFilter(_DropLines(fragments))
