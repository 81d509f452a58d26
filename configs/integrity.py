"""Damaged run-folder files: a check for each kind of file, and the error that names one.

Every file the project writes is written atomically, so a damaged file comes from outside: a full disk, a copy that
stopped, a synced folder. Left alone, ``torch.load`` fails deep in its zip reader with no word of which file it read,
``TensorDict.load_memmap`` pads a short memmap with zeros (and grows it on disk), and a config cut at a line end
still parses, with the missing keys filled by defaults. So each kind is checked before it is read.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from configs.errors import UsageError

# The first and last lines of every config.yaml: the first says the file is sealed, the last holds the SHA-256 of the
# text above it, so a file cut anywhere (even before its last line) is told from a whole one.
CONFIG_HEADER = "# run config, sealed: the last line holds the SHA-256 of the lines above it\n"
CONFIG_SEAL = "# sha256 of the lines above: "
TORCH_SUFFIXES = (".ckpt", ".pt", ".pth")


class DamagedFileError(UsageError):
    """A file of a run folder that cannot be read. The front doors print it with what to do and exit with code 2.

    Args:
        path: the file (or memmap folder).
        reason: what is wrong with it, in a few words.
        advice: what the user can do, appended to the message after a semicolon.
    """

    def __init__(self, path: str | Path, reason: str, *, advice: str = "") -> None:
        self.path, self.reason, self.advice = Path(path), reason, advice
        super().__init__(f"{self.path} cannot be read ({reason})" + (f"; {advice}" if advice else ""))


def _short(err: BaseException) -> str:
    """The first sentence of an exception's message (torch's zip errors run to a paragraph)."""
    text = " ".join(str(err).split()) or type(err).__name__
    return text.split(". ")[0].rstrip(".")


def torch_file_problem(path: Path) -> str | None:
    """Why ``path`` is not a complete torch file (zip members and their CRCs checked), or None when it is."""
    size = path.stat().st_size
    if size == 0:
        return "empty: 0 bytes"
    try:
        with zipfile.ZipFile(path) as z:
            bad = z.testzip()
    except (zipfile.BadZipFile, OSError, EOFError) as err:
        return f"cut short or not a torch file: {size:,} bytes, {_short(err)}"
    return f"member {bad} fails its checksum" if bad else None


def _itemsize(dtype: str) -> int | None:
    import torch

    value = getattr(torch, str(dtype).removeprefix("torch."), None)
    return value.itemsize if isinstance(value, torch.dtype) else None


def tensordict_folder_problem(path: Path) -> str | None:
    """Why a folder written by ``TensorDict.memmap`` is incomplete (meta.json unreadable, a ``.memmap`` file missing
    or of the wrong size), or None when every file is there at full size."""
    meta_path = path / "meta.json"
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError) as err:
        return f"meta.json unreadable: {_short(err)}"
    for key, entry in meta.items():
        if isinstance(entry, dict) and "shape" in entry and "dtype" in entry:
            itemsize = _itemsize(entry["dtype"])
            numel = 1
            for n in entry["shape"]:
                numel *= int(n)
            if itemsize is None or numel == 0:
                continue
            file = path / f"{key}.memmap"
            if not file.is_file():
                return f"{file.name} is missing"
            if file.stat().st_size != numel * itemsize:
                return f"{file.name} holds {file.stat().st_size:,} of {numel * itemsize:,} bytes"
    for sub in path.iterdir():
        if sub.is_dir() and (sub / "meta.json").is_file():
            problem = tensordict_folder_problem(sub)
            if problem:
                return f"{sub.name}/{problem}"
    return None


def seal_config_text(body: str) -> str:
    """``body`` (a YAML document) between the header line and the seal line."""
    text = CONFIG_HEADER + body
    return f"{text}{CONFIG_SEAL}{hashlib.sha256(text.encode()).hexdigest()}\n"


def config_problem(text: str) -> str | None:
    """Why a config.yaml's text is not whole (its seal is missing or does not match), or None when it is.

    A file without the header line was written before configs were sealed and is taken as it is.
    """
    if not text.startswith(CONFIG_HEADER):
        return None
    head, sep, tail = text.rpartition(CONFIG_SEAL)
    if not sep:
        return f"cut short: {len(text.encode()):,} bytes, its seal line is gone"
    if tail.count("\n") > 1 or hashlib.sha256(head.encode()).hexdigest() != tail.strip():
        return "cut short or changed: its text does not match its seal line"
    return None


def unsealed_config_problem(text: str) -> str | None:
    """For a config without a seal: whether it still parses as a YAML mapping (a cut inside a value may not)."""
    import yaml

    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        return f"not valid YAML: {_short(err)}"
    return None if isinstance(data, dict) else "not a YAML mapping"


def file_problem(path: str | Path) -> str | None:
    """Why a run-folder file cannot be read, by kind (torch file, memmap folder, JSON, config.yaml), or None.

    A missing file is a problem too ("missing"); a file of another kind is only checked to exist.
    """
    path = Path(path)
    if path.is_dir():
        if (path / "meta.json").is_file():
            return tensordict_folder_problem(path)
        return None
    if not path.is_file():
        return "missing"
    if path.suffix in TORCH_SUFFIXES:
        return torch_file_problem(path)
    if path.suffix == ".json":
        try:
            json.loads(path.read_text())
        except (OSError, ValueError) as err:
            return f"not valid JSON: {_short(err)}"
        return None
    if path.suffix == ".yaml":
        text = path.read_text(errors="replace")
        return config_problem(text) or (unsealed_config_problem(text) if not text.startswith(CONFIG_HEADER) else None)
    return None


def checked(path: str | Path) -> Path:
    """``path``, after :func:`file_problem` found nothing wrong with it.

    Raises:
        DamagedFileError: naming the file and what is wrong.
    """
    problem = file_problem(path)
    if problem:
        raise DamagedFileError(path, problem)
    return Path(path)


def read_torch(path: str | Path) -> Any:
    """``torch.load`` of a checked file on the CPU.

    Raises:
        DamagedFileError: the file is missing, cut short, or does not unpickle.
    """
    import torch

    path = checked(path)
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # a whole zip that still does not unpickle: a foreign or corrupted file
        raise DamagedFileError(path, f"torch.load failed: {type(err).__name__}: {_short(err)}") from None


def artifact_units(root: str | Path) -> Iterator[Path]:
    """Every checkable unit under ``root``: torch and JSON files, and memmap folders as one unit each.

    Hidden entries (``.name.tmp``, the half-written files of an atomic write that was killed) are skipped: nothing
    reads them.
    """
    root = Path(root)
    if not root.is_dir():
        return
    for dirpath, dirnames, filenames in os.walk(root):
        here = Path(dirpath)
        if "meta.json" in filenames and here != root:
            dirnames[:] = []
            yield here
            continue
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        for name in sorted(filenames):
            if not name.startswith(".") and Path(name).suffix in (*TORCH_SUFFIXES, ".json"):
                yield here / name
