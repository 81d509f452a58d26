"""Checkpoints, folders and content-addressed arrays are written atomically; every epoch reseeds the same way."""

import lightning.pytorch as pl
import torch

from callbacks.checkpoint import AtomicCheckpointIO
from callbacks.guards import EpochSeed


def test_atomic_save_round_trip_and_no_partial_file(tmp_path, monkeypatch):
    io = AtomicCheckpointIO()
    path = tmp_path / "last.ckpt"
    io.save_checkpoint({"w": torch.arange(3)}, path)
    assert torch.equal(io.load_checkpoint(path)["w"], torch.arange(3))

    def boom(*args, **kwargs):
        raise KeyboardInterrupt  # as if the run were killed mid-write

    monkeypatch.setattr(torch, "save", boom)
    try:
        io.save_checkpoint({"w": torch.zeros(3)}, path)
    except KeyboardInterrupt:
        pass
    # the previous complete checkpoint is still there, untouched
    assert torch.equal(io.load_checkpoint(path)["w"], torch.arange(3))


def test_epoch_seed_depends_on_seed_and_epoch_only():
    class T:
        current_epoch = 4

    a, b = EpochSeed(1), EpochSeed(1)
    a.on_train_epoch_start(T(), None)
    x = torch.rand(3)
    b.on_train_epoch_start(T(), None)
    assert torch.equal(x, torch.rand(3))
    assert EpochSeed(1).epoch_seed(4) != EpochSeed(2).epoch_seed(4) != EpochSeed(1).epoch_seed(5)
    assert isinstance(a, pl.Callback)


def test_atomic_folder_replaces_whole_or_leaves_the_old_one(tmp_path):
    from configs.run import atomic_folder

    dst = tmp_path / "entry"
    with atomic_folder(dst) as tmp:
        (tmp / "a.txt").write_text("one")
    assert (dst / "a.txt").read_text() == "one"
    try:
        with atomic_folder(dst) as tmp:
            (tmp / "a.txt").write_text("two")
            raise KeyboardInterrupt  # killed while writing the new folder
    except KeyboardInterrupt:
        pass
    assert (dst / "a.txt").read_text() == "one"
    with atomic_folder(dst) as tmp:
        (tmp / "b.txt").write_text("three")
    assert sorted(p.name for p in dst.iterdir()) == ["b.txt"]  # replaced, not merged
    assert sorted(p.name for p in tmp_path.iterdir()) == ["entry"]  # no temporary folder left behind


def test_content_addressed_array_is_named_by_its_hash(tmp_path):
    import hashlib

    import numpy as np

    from memory.data.format import write_array

    rows = np.arange(6, dtype=np.int64).reshape(3, 2)
    spec = write_array(tmp_path, "pairs", np.int64, (2,), lambda f: f.append(rows))
    sha = hashlib.sha256(rows.tobytes()).hexdigest()
    assert spec == {"file": f"pairs-{sha[:12]}.bin", "dtype": "int64", "shape": [3, 2], "sha256": sha}
    assert (tmp_path / spec["file"]).read_bytes() == rows.tobytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == [spec["file"]]
