"""The files of a generative-replay strategy in its artifact folder: small JSON records, atomic saves, pruning.

The folder holds ``generator-bucket-XX.ckpt`` (and CRIL's ``dynamics-bucket-XX.pt``) and one ``bucket-XX/`` folder
per bucket with its replay and training scratch; only the last finished bucket's files are kept.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path
from typing import Any

import torch

from configs.integrity import checked


def write_json(path: Path, data: Any) -> None:
    from configs import write_json_atomic

    write_json_atomic(path, data)


def read_json(path: Path) -> Any:
    return json.loads(checked(path).read_text())


def save_atomic(obj: Any, path: Path) -> None:
    from configs.run import atomic_file

    with atomic_file(path) as f:
        torch.save(obj, f)


def prune(root: Path, generator_bucket: int) -> None:
    """Delete artifacts older than the last finished bucket's generator (the checkpoint no longer needs them).

    The finished bucket's replay stays until the next bucket start: ``last.ckpt`` (saved at the finished bucket's
    last epoch) still names it until the new bucket's first epoch is checkpointed, and a run resumed from that
    checkpoint reads it back before the new bucket's start fires again. Its training scratch goes now.

    Args:
        root: the strategy's artifact folder.
        generator_bucket: the 0-based index of the last bucket whose generator training finished.
    """
    keep = generator_bucket + 1  # 1-based number of the bucket whose files stay
    for path in root.iterdir():  # generator-bucket-03.ckpt, dynamics-bucket-03.pt, bucket-03/
        match = re.search(r"bucket-(\d+)(\.[A-Za-z]+)?$", path.name)
        if match and int(match.group(1)) < keep:
            shutil.rmtree(path) if path.is_dir() else path.unlink()
    done = root / f"bucket-{keep:02d}"
    if done.is_dir():  # the finished bucket's training scratch and replay chunks are done with
        for path in done.iterdir():
            if path.name != "replay":
                shutil.rmtree(path) if path.is_dir() else path.unlink()
