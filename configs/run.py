"""The run folder: one place per experiment for the resolved config, checkpoints, logs and metrics.

Layout::

    RUN_DIR/
      config.yaml        the resolved config (every preset layer and override applied)
      checkpoints/       last.ckpt (resume point) plus the per-bucket or per-epoch checkpoints
      logs/              Lightning loggers (CSV always, TensorBoard when installed)
      metrics.json       final metrics, written atomically
      *.csv, *.png       tables and plots written by callbacks
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

from configs.errors import UsageError


def write_json_atomic(path: str | Path, data: Any) -> None:
    """Write JSON so that a reader never sees a half-written file (write to a temporary file, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(data, f, indent=2, sort_keys=True, default=float)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


class RunFolder:
    """A run folder on disk.

    Args:
        path: the folder.

    Examples:
        >>> run = RunFolder.create(None, prefix="tdgr-cw10")  # doctest: +SKIP
        >>> run.save_config({"seed": 1})  # doctest: +SKIP
    """

    CONFIG = "config.yaml"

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
    ) -> "RunFolder":
        """Make a new run folder.

        Args:
            path: where to put it; ``None`` picks ``root/prefix-YYYYmmdd-HHMMSS``.
            prefix: name stem used when ``path`` is ``None``.
            root: parent folder used when ``path`` is ``None``.
            subfolders: make ``checkpoints/`` and ``logs/``; ``False`` for a folder that only groups runs
                (several seeds, each in a run folder of its own).

        Raises:
            UsageError: ``path`` already holds a run (use ``--resume`` for that).
        """
        if path is None:
            stamp = time.strftime("%Y%m%d-%H%M%S")
            path = Path(root) / f"{prefix}-{stamp}"
            n = 1
            while path.exists():
                n += 1
                path = Path(root) / f"{prefix}-{stamp}-{n}"
        run = cls(path)
        if run.config_path.exists():
            raise UsageError(f"run folder {str(run.path)!r} already holds a run; pass --resume {run.path} to continue it")
        run.path.mkdir(parents=True, exist_ok=True)
        if subfolders:
            run.checkpoints.mkdir(exist_ok=True)
            run.logs.mkdir(exist_ok=True)
        return run

    @classmethod
    def open(cls, path: str | Path) -> "RunFolder":
        """Reopen an existing run folder for ``--resume``.

        Raises:
            UsageError: the folder does not exist or holds no ``config.yaml``.
        """
        run = cls(path)
        if not run.config_path.is_file():
            raise UsageError(f"cannot resume {str(run.path)!r}: no {cls.CONFIG} there (is it a run folder?)")
        run.checkpoints.mkdir(exist_ok=True)
        run.logs.mkdir(exist_ok=True)
        return run

    def save_config(self, config: dict[str, Any]) -> None:
        """Write the resolved config (atomically)."""
        fd, tmp = tempfile.mkstemp(dir=self.path, prefix=".config.", suffix=".tmp")
        with os.fdopen(fd, "w") as f:
            yaml.safe_dump(config, f, sort_keys=False)
        os.replace(tmp, self.config_path)

    def load_config(self) -> dict[str, Any]:
        """Read the resolved config back."""
        from configs.compose import load_yaml

        return load_yaml(self.config_path)

    def last_checkpoint(self) -> Path | None:
        """The checkpoint to resume from, or ``None`` if the run was killed before its first one."""
        last = self.checkpoints / "last.ckpt"
        return last if last.is_file() else None

    def write_metrics(self, metrics: dict[str, Any]) -> None:
        """Write ``metrics.json`` atomically."""
        write_json_atomic(self.metrics_path, metrics)


def make_loggers(run: RunFolder) -> list:
    """Lightning loggers writing into ``run.logs``: CSV always, TensorBoard when it is installed.

    The same folder is reused on resume, so logs of a resumed run continue where they stopped.
    """
    from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger

    loggers: list = [CSVLogger(save_dir=str(run.path), name="logs", version="csv")]
    try:
        import tensorboard  # noqa: F401
    except ImportError:
        pass
    else:
        loggers.append(TensorBoardLogger(save_dir=str(run.path), name="logs", version="tensorboard"))
    return loggers
