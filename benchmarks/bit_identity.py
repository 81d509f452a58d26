"""Are two run folders the same run? Every tensor of every checkpoint, every stored buffer and every record.

A refactoring that claims no behaviour change is checked by running the same command before and after it into two
run folders and comparing them here:

* every ``*.ckpt`` / ``*.pt`` file present in either folder: the same nested keys, every tensor ``torch.equal``
  (same dtype and shape), every other leaf equal;
* every ``*.memmap`` file (replay buffers, datasets): the same bytes;
* the records ``metrics.json``, ``replay_quality.json``, ``success_matrix.csv``: equal.

Wall-clock numbers (``timing``, ``elapsed``, ``*_seconds``) are not compared, and an absolute path is compared by its
last component only (the two runs live in different folders; cache folder names carry their content hash).

Examples:
    python -m lifelong.fit --strategy tdgr --tasks hammer,push-wall --preset smoke --seed 1 --run-dir runs/a
    python -m lifelong.fit --strategy tdgr --tasks hammer,push-wall --preset smoke --seed 1 --run-dir runs/b
    python benchmarks/bit_identity.py runs/a runs/b      # exit 1 on any difference
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch

CHECKPOINTS = (".ckpt", ".pt")
BUFFERS = (".memmap",)
RECORDS = ("metrics.json", "replay_quality.json", "success_matrix.csv")
VOLATILE = ("timing", "seconds", "time", "duration", "elapsed")


def _volatile(key: str) -> bool:
    key = key.lower()
    return any(key == v or key.endswith(f"_{v}") for v in VOLATILE)


def _leaf(value: Any) -> Any:
    if isinstance(value, str) and value.startswith("/"):
        return Path(value).name
    return value


def differences(a: Any, b: Any, where: str = "") -> Iterator[str]:
    """Every place where two nested structures (dicts, lists, tensors, leaves) differ, as ``path: what``."""
    if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
        if not (isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor)):
            yield f"{where}: tensor against {type(b if isinstance(a, torch.Tensor) else a).__name__}"
        elif a.dtype != b.dtype or a.shape != b.shape:
            yield f"{where}: {a.dtype}{list(a.shape)} against {b.dtype}{list(b.shape)}"
        elif not torch.equal(a, b):
            yield f"{where}: tensors differ"
        return
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b), key=str):
            if isinstance(key, str) and _volatile(key):
                continue
            if key not in a or key not in b:
                yield f"{where}/{key}: only in {'the second' if key not in a else 'the first'}"
                continue
            yield from differences(a[key], b[key], f"{where}/{key}")
        return
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        if len(a) != len(b):
            yield f"{where}: {len(a)} items against {len(b)}"
            return
        for i, (x, y) in enumerate(zip(a, b)):
            yield from differences(x, y, f"{where}[{i}]")
        return
    if hasattr(a, "state_dict") and hasattr(b, "state_dict") and type(a) is type(b):
        yield from differences(a.state_dict(), b.state_dict(), where)
        return
    if isinstance(a, float) and isinstance(b, float) and a != a and b != b:  # both NaN
        return
    if _leaf(a) != _leaf(b):
        yield f"{where}: {a!r} against {b!r}"


def _files(root: Path, suffixes: tuple[str, ...]) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file() and p.suffix in suffixes}


def compare(first: Path, second: Path) -> list[str]:
    """All differences between two run folders (empty: the same run)."""
    out: list[str] = []
    for suffixes, kind in ((CHECKPOINTS, "checkpoint"), (BUFFERS, "buffer")):
        a, b = _files(first, suffixes), _files(second, suffixes)
        out += [f"{f}: only in {first if f in a else second}" for f in sorted(a ^ b)]
        for name in sorted(a & b):
            if kind == "buffer":
                if (first / name).read_bytes() != (second / name).read_bytes():
                    out.append(f"{name}: bytes differ")
                continue
            x = torch.load(first / name, map_location="cpu", weights_only=False)
            y = torch.load(second / name, map_location="cpu", weights_only=False)
            out += [f"{name}{d}" for d in differences(x, y)]
    for name in RECORDS:
        pa, pb = first / name, second / name
        if pa.is_file() != pb.is_file():
            out.append(f"{name}: only in {first if pa.is_file() else second}")
        elif pa.is_file():
            if name.endswith(".json"):
                out += [f"{name}{d}" for d in differences(json.loads(pa.read_text()), json.loads(pb.read_text()))]
            elif pa.read_text() != pb.read_text():
                out.append(f"{name}: differs")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Compare two run folders: every checkpoint tensor, buffer and record.")
    p.add_argument("first", type=Path)
    p.add_argument("second", type=Path)
    args = p.parse_args(argv)
    for folder in (args.first, args.second):
        if not folder.is_dir():
            print(f"bit_identity: no run folder at {folder}", file=sys.stderr)
            return 2
    found = compare(args.first, args.second)
    checked = len(_files(args.first, CHECKPOINTS)) + len(_files(args.first, BUFFERS))
    for line in found:
        print(line)
    print(f"bit_identity: {checked} checkpoints and buffers compared, "
          f"{'identical' if not found else f'{len(found)} differences'}")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
