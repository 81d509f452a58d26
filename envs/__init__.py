"""Benchmarks as data, simulators, scripted and programmed experts, evaluation workers (no training code)."""

from __future__ import annotations

import os
from pathlib import Path


def cache_root() -> Path:
    """Where generated data are cached: ``$LONGHORIZON_CACHE`` if set, else ``~/.cache/longhorizon``.

    Demonstrations go to ``demos/`` (Meta-World) and ``memory/`` (memory tasks), single-task references to
    ``reference/``.
    """
    root = os.environ.get("LONGHORIZON_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "longhorizon"
