"""The run kernel both chapters share: one seed derivation, one exit-code policy, one resume key set, thin front
doors with no import circle."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

from callbacks.guards import EpochSeed, NonFiniteLossError
from configs.errors import ConfigError, UsageError
from configs.integrity import DamagedFileError
from configs.kernel import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,
    derive_seed,
    epoch_seed,
    run_command,
)

ROOT = Path(__file__).resolve().parents[1]


def test_derive_seed_is_stable_across_processes_and_separates_its_parts():
    here = [derive_seed(1, "epoch", e) for e in range(3)] + [derive_seed(1, "batches", 0), derive_seed(2, "epoch", 0)]
    code = ("from configs.kernel import derive_seed; "
            "print([derive_seed(1, 'epoch', e) for e in range(3)] + [derive_seed(1, 'batches', 0), "
            "derive_seed(2, 'epoch', 0)])")
    there = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True,
                           env={"PYTHONHASHSEED": "123", "PATH": ""}).stdout
    assert str(here) == there.strip()
    assert len(set(here)) == len(here) and all(0 <= s < 2**31 - 1 for s in here)
    assert derive_seed(1, 23) != derive_seed(12, 3)  # parts are delimited, not concatenated
    assert EpochSeed(7).epoch_seed(4) == epoch_seed(7, 4) == (7 * 1_000_003 + 4 * 7919) % (2**31 - 1)
    assert epoch_seed(7, 4, "batches") == epoch_seed(7, 4) + 17  # memory's batch order, as before
    with pytest.raises(ValueError, match="accepted: epoch, batches"):
        epoch_seed(1, 0, "shuffle")


@pytest.mark.parametrize("error, code", [
    (UsageError("unknown task 'x'; accepted: a, b"), EXIT_USAGE),
    (ConfigError("config key 'train.lr' must be > 0"), EXIT_USAGE),
    (DamagedFileError("run/config.yaml", "it is cut short"), EXIT_USAGE),
    (NonFiniteLossError("loss is nan at step 3"), EXIT_FAILED),
    (KeyboardInterrupt(), EXIT_INTERRUPTED),
])
def test_run_command_maps_each_failure_to_one_exit_code_and_one_line(error, code, capsys):
    def body():
        raise error

    assert run_command("some.fit", body) == code
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("some.fit: ")
    assert run_command("some.fit", lambda: None) == EXIT_OK


def test_ctrl_c_inside_a_lightning_fit_exits_130_with_the_resume_line(capsys):
    import lightning.pytorch as pl
    import torch

    class Interrupted(pl.LightningModule):  # Lightning catches the KeyboardInterrupt and calls sys.exit(1) itself
        def __init__(self):
            super().__init__()
            self.layer = torch.nn.Linear(1, 1)

        def training_step(self, batch, batch_idx):
            raise KeyboardInterrupt

        def configure_optimizers(self):
            return torch.optim.SGD(self.parameters(), lr=0.1)

    data = torch.utils.data.DataLoader(torch.utils.data.TensorDataset(torch.zeros(4, 1)), batch_size=2)
    trainer = pl.Trainer(max_epochs=1, accelerator="cpu", logger=False, enable_checkpointing=False,
                         enable_progress_bar=False, enable_model_summary=False)
    import signal

    handler = signal.getsignal(signal.SIGINT)
    try:
        assert run_command("some.fit", lambda: trainer.fit(Interrupted(), data)) == EXIT_INTERRUPTED
    finally:
        signal.signal(signal.SIGINT, handler)  # Lightning leaves Ctrl-C ignored for its shutdown
    assert "some.fit: interrupted; continue with --resume RUN_DIR" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # any other exit passes through
        run_command("some.fit", lambda: sys.exit(3))


@pytest.mark.parametrize("where", ["outside a fit", "inside a lightning fit"])
def test_sigterm_stops_a_command_as_ctrl_c_does_with_exit_130(where, capsys):
    import signal

    import lightning.pytorch as pl
    import torch

    class Terminated(pl.LightningModule):  # the signal arrives during a training step, as a scheduler's stop does
        def __init__(self):
            super().__init__()
            self.layer = torch.nn.Linear(1, 1)

        def training_step(self, batch, batch_idx):
            os.kill(os.getpid(), signal.SIGTERM)
            return self.layer(batch[0]).sum()

        def configure_optimizers(self):
            return torch.optim.SGD(self.parameters(), lr=0.1)

    def body():
        if where == "outside a fit":
            os.kill(os.getpid(), signal.SIGTERM)
            return None
        data = torch.utils.data.DataLoader(torch.utils.data.TensorDataset(torch.zeros(8, 1)), batch_size=2)
        trainer = pl.Trainer(max_epochs=3, accelerator="cpu", logger=False, enable_checkpointing=False,
                             enable_progress_bar=False, enable_model_summary=False)
        trainer.fit(Terminated(), data)
        return None

    before = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        assert run_command("some.fit", body) == EXIT_INTERRUPTED  # not 0 (Lightning's SIGTERMException), not killed
    finally:
        signal.signal(signal.SIGINT, before[signal.SIGINT])  # Lightning leaves Ctrl-C ignored for its shutdown
    assert capsys.readouterr().err.strip().endswith("some.fit: interrupted; continue with --resume RUN_DIR")
    assert signal.getsignal(signal.SIGTERM) is before[signal.SIGTERM]  # the command's handler is put back


def test_a_sigtermed_front_door_exits_130_naming_how_to_resume(tmp_path):
    code = ("import os, signal, sys; from configs.kernel import run_command; "
            "sys.exit(run_command('some.fit', lambda: os.kill(os.getpid(), signal.SIGTERM)))")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == EXIT_INTERRUPTED, done.stderr
    assert done.stderr.strip() == "some.fit: interrupted; continue with --resume RUN_DIR"
    named = code.replace("SIGTERM)))", "SIGTERM), interrupted=lambda: 'continue with --resume runs/made-by-body'))")
    done = subprocess.run([sys.executable, "-c", named], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == EXIT_INTERRUPTED  # the line is made when printed: the front door names its folder
    assert done.stderr.strip() == "some.fit: continue with --resume runs/made-by-body"


def test_run_command_lets_a_damaged_file_be_explained():
    seen = []

    def body():
        raise DamagedFileError("run/checkpoints/last.ckpt", "it does not read")

    assert run_command("x", body, explain=lambda err: seen.append(err) or "use --from-previous") == EXIT_USAGE
    assert seen and seen[0].path.name == "last.ckpt"


def test_both_chapters_accept_the_same_hardware_keys_on_resume():
    from lifelong.run import RESUME_KEYS as LIFELONG
    from memory.config import RESUME_KEYS as MEMORY

    assert LIFELONG is MEMORY and "trainer.threads" in MEMORY  # one key set, named alike in both chapters


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
    return out


def test_front_doors_are_shells_over_libraries_with_no_circle():
    library = {"lifelong.run": ROOT / "lifelong/run.py", "memory.run": ROOT / "memory/run.py",
               "memory.config": ROOT / "memory/config.py", "configs.kernel": ROOT / "configs/kernel.py"}
    doors = {"lifelong.fit": ROOT / "lifelong/fit.py", "lifelong.reference": ROOT / "lifelong/reference.py",
             "memory.fit": ROOT / "memory/fit.py"}
    for name, path in library.items():  # no library module imports a front door
        assert not _imports(path) & set(doors), name
    assert "lifelong.fit" not in _imports(doors["lifelong.reference"])
    assert "lifelong.reference" not in _imports(doors["lifelong.fit"])
    for path in doors.values():  # thin: argument parsing and hand-over only
        assert len(path.read_text().splitlines()) < 260, path


def test_a_closed_output_pipe_ends_a_command_quietly():
    import os

    # `python -m experiments list | head -1`: the reader goes away before the command has written everything
    r, w = os.pipe()
    os.close(r)
    proc = subprocess.run([sys.executable, "-m", "experiments", "list"], stdout=w, stderr=subprocess.PIPE, text=True,
                          cwd=Path(__file__).resolve().parents[1])
    os.close(w)
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr


def test_precision_auto_takes_bf16_only_where_it_is_native(monkeypatch):
    import torch

    from configs import kernel

    monkeypatch.setattr(kernel, "native_bf16_cpu", lambda: False)
    assert kernel.resolve_precision("auto", accelerator="cpu") == "32-true"
    monkeypatch.setattr(kernel, "native_bf16_cpu", lambda: True)
    assert kernel.resolve_precision("auto", accelerator="cpu") == "bf16-mixed"
    assert kernel.resolve_precision("bf16-mixed", accelerator="cpu") == "bf16-mixed"  # an explicit choice is kept
    assert kernel.resolve_precision("32-true", accelerator="cpu") == "32-true"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: False)
    assert kernel.resolve_precision("auto", accelerator="cuda") == "32-true"
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: True)
    assert kernel.resolve_precision("auto", accelerator="auto") == "bf16-mixed"


_MMAP_BLOCKS_AFTER_A_BIG_TENSOR = """
import ctypes, sys
import torch
from configs.kernel import prepare_process
prepare_process(1)

class MallInfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks",
                 "keepcost")]

mallinfo2 = ctypes.CDLL(None).mallinfo2
mallinfo2.restype = MallInfo2
before = mallinfo2().hblks
x = torch.ones(64 * 2**20 // 4)  # 64 MB, above glibc's largest mmap threshold
print(mallinfo2().hblks - before, float(x.sum()))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's allocator")
@pytest.mark.parametrize("setting, mapped", [(None, False), ("default", True)])
def test_runs_keep_freed_memory_in_the_heap_unless_told_otherwise(setting, mapped):
    env = {k: v for k, v in os.environ.items() if k != "LONGHORIZON_MALLOC"}
    if setting:
        env["LONGHORIZON_MALLOC"] = setting
    out = subprocess.run([sys.executable, "-c", _MMAP_BLOCKS_AFTER_A_BIG_TENSOR], cwd=ROOT, env=env,
                         capture_output=True, text=True, check=True).stdout.split()
    # a 64 MB tensor is its own mmap block under glibc's default, a heap chunk once freed memory is kept
    assert (int(out[0]) > 0) is mapped
    assert float(out[1]) == 64 * 2**20 // 4


_RESIDENT_AFTER_A_FREED_TENSOR = """
import torch
from configs.kernel import prepare_process, release_freed_memory
def anon():
    return int(next(l for l in open("/proc/self/status") if l.startswith("RssAnon")).split()[1]) // 1024
prepare_process(1)
x = torch.ones(512 * 2**20 // 4)  # 512 MB, touched
del x
kept = anon()
released = release_freed_memory()
print(kept, anon(), released)
"""


@pytest.mark.parametrize("setting", [None, "default"])
def test_freed_memory_kept_in_the_heap_goes_back_when_released(setting):
    env = {k: v for k, v in os.environ.items() if k != "LONGHORIZON_MALLOC"}
    if setting:
        env["LONGHORIZON_MALLOC"] = setting
    out = subprocess.run([sys.executable, "-c", _RESIDENT_AFTER_A_FREED_TENSOR], cwd=ROOT, env=env,
                         capture_output=True, text=True, check=True).stdout.split()
    kept, after, released = int(out[0]), int(out[1]), out[2] == "True"
    if setting is None:  # kept: the freed 512 MB stay resident until released
        assert released and kept - after > 400, out
    else:  # glibc's default unmapped it when freed; there is nothing to release
        assert not released and kept < 400, out


def test_an_unknown_malloc_setting_is_refused_naming_it_before_the_command_runs(monkeypatch, capsys):
    from configs.kernel import keep_freed_memory

    monkeypatch.setenv("LONGHORIZON_MALLOC", "jemalloc")
    with pytest.raises(ConfigError, match="LONGHORIZON_MALLOC is 'jemalloc'; accepted: keep"):
        keep_freed_memory()
    ran = []
    assert run_command("memory.fit", lambda: ran.append(1)) == EXIT_USAGE
    assert ran == []  # refused before the body (which would make the run folder)
    assert "memory.fit: error: environment variable LONGHORIZON_MALLOC is 'jemalloc'" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [
    ["lifelong.fit", "--no-such-flag"], ["lifelong.reference", "--no-such-flag"], ["lifelong.report"],
    ["lifelong.toy", "--preset", "tiny"], ["memory.fit", "--task", "hallway", "--seed", "1,2"],
    ["memory.evaluate", "run", "--policies", "lru"], ["memory.plots"], ["memory.annotate"],
    ["experiments", "run", "cw10", "--parallel", "x"],
])
def test_every_command_refuses_a_bad_flag_in_one_line_with_exit_2(argv):
    proc = subprocess.run([sys.executable, "-m", *argv], capture_output=True, text=True, cwd=ROOT)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert ": error: " in lines[0] and lines[0].endswith("(see --help)"), lines[0]


def test_help_prints_docstrings_without_their_markup():
    from configs.cli import help_text

    assert help_text("``a.json`` (:mod:`memory.cache`, :func:`~x.y`), **t-DGR**") == "a.json (memory.cache, x.y), t-DGR"
    for module in ("memory.evaluate", "lifelong.toy"):  # the two whose --help is their module docstring
        out = subprocess.run([sys.executable, "-m", module, "--help"], capture_output=True, text=True, cwd=ROOT)
        assert out.returncode == 0 and ("--tokens" in out.stdout or "--preset" in out.stdout), out.stderr
        assert "``" not in out.stdout and ":mod:" not in out.stdout and "**" not in out.stdout, out.stdout
