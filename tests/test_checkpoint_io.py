"""Checkpoints are written atomically and every epoch reseeds the same way."""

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
