"""Records: a finished run folder, copied without its checkpoints and with paths written relative to it.

A record is what ``docs/results/<chapter>/<run>/`` keeps of a run: its config, metrics, logs and plots, no
checkpoints or strategy state, and no path of the machine it ran on (the run folder's own path becomes ``.``, the
cache root ``$LONGHORIZON_CACHE``, the project's checkout the project-relative path, an installed package's folder
``site-packages/...`` and the interpreter's standard library ``python3.X/...``, as in a warning's file name).
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

from configs.run import atomic_folder

# What a record leaves out: model weights and replay state (large, and rebuilt by resuming the run), the locks.
PROJECT_ROOT = Path(__file__).resolve().parents[1]
_SITE_PACKAGES = re.compile(r"(?<![\w.~$-])/[^\s'\"():]*/(site-packages|dist-packages)/")
_STDLIB = re.compile(r"(?<![\w.~$-])/[^\s'\"():]*/lib/(python3\.\d+)/")
SKIP_DIRS = {"checkpoints", "strategy_state", "__pycache__"}
SKIP_FILES = {"harness.lock", "run.lock"}
SKIP_SUFFIXES = {".ckpt", ".pt", ".pth", ".tmp"}
TEXT_SUFFIXES = {".json", ".yaml", ".yml", ".csv", ".log", ".txt", ".md"}


def cache_roots() -> list[str]:
    roots = [os.environ.get("LONGHORIZON_CACHE", ""), str(Path("~/.cache/longhorizon").expanduser())]
    return [r.rstrip("/") for r in roots if r]


def scrub_text(text: str, folder: Path, extra: dict[str, str] | None = None) -> str:
    """``text`` with the run folder's absolute path written as ``.``, the cache root as ``$LONGHORIZON_CACHE`` and
    the project's checkout as ``.`` too (longest first, so a folder inside another is written relative to itself),
    and any installed package's path from ``site-packages/`` on, a standard-library path from ``python3.X/`` on."""
    text = _SITE_PACKAGES.sub(lambda m: m.group(1) + "/", text)
    text = _STDLIB.sub(lambda m: m.group(1) + "/", text)
    pairs = {str(folder.resolve()): ".", str(folder.absolute()): ".", str(PROJECT_ROOT): "."}
    for root in cache_roots():
        pairs[root] = "$LONGHORIZON_CACHE"
    pairs.update(extra or {})
    for old in sorted(pairs, key=len, reverse=True):
        if old in (".", ""):
            continue
        new = pairs[old]
        text = text.replace(old + "/", "" if new == "." else new + "/").replace(old, new)
    return text


def _results(metrics: dict, prefix: str = "") -> dict[str, float]:
    """The numeric results of a ``metrics.json`` (nested keys joined by dots), its clock and counters left out."""
    out: dict[str, float] = {}
    for key, value in metrics.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_results(value, name + "."))
        elif isinstance(value, (int, float)) and not isinstance(value, bool) and not any(
                word in key for word in ("seconds", "step", "epoch", "trials", "time")):
            out[name] = float(value)
    return out


def changed_results(old: dict, new: dict) -> list[str]:
    """What a new record changes in an older one's results, as ``key old -> new`` (``none`` where one side has no
    such result); empty when the two give the same numbers."""
    a, b = _results(old), _results(new)

    def shown(x: float | None) -> str:
        return "none" if x is None else f"{x:.4g}"

    return [f"{k} {shown(a.get(k))} -> {shown(b.get(k))}" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]


def copy_record(src: str | Path, dst: str | Path, *, extra: dict[str, str] | None = None) -> Path:
    """Copy the finished run ``src`` to the record folder ``dst`` (replacing it).

    Raises:
        FileNotFoundError: ``src`` has no ``metrics.json`` (not a finished run).
    """
    src, dst = Path(src), Path(dst)
    if not (src / "metrics.json").is_file():
        raise FileNotFoundError(f"{src}: no metrics.json (the run has not finished)")
    with atomic_folder(dst) as tmp:
        for path in sorted(src.rglob("*")):
            rel = path.relative_to(src)
            if any(part in SKIP_DIRS for part in rel.parts) or path.name in SKIP_FILES or path.suffix in SKIP_SUFFIXES:
                continue
            target = tmp / rel
            if path.is_dir():
                target.mkdir(parents=True, exist_ok=True)
                continue
            target.parent.mkdir(parents=True, exist_ok=True)
            if path.suffix in TEXT_SUFFIXES:
                target.write_text(scrub_text(path.read_text(errors="replace"), src, extra))
            else:
                shutil.copy2(path, target)
    return dst


def scrub_folder(folder: str | Path, replacements: dict[str, str]) -> list[Path]:
    """Rewrite the text files of an existing record in place with ``replacements`` (old path -> new text);
    returns the files changed."""
    changed = []
    folder = Path(folder)
    for path in sorted(folder.rglob("*")):
        if path.is_file() and path.suffix in TEXT_SUFFIXES:
            text = path.read_text(errors="replace")
            new = text
            for old in sorted(replacements, key=len, reverse=True):
                new = new.replace(old, replacements[old])
            if new != text:
                path.write_text(new)
                changed.append(path)
    return changed
