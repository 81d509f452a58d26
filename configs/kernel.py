"""The run kernel both chapters' front doors stand on: process set-up, the Trainer, seeds and exit codes.

``python -m lifelong.fit``, ``python -m lifelong.reference`` and ``python -m memory.fit`` are argparse shells over
library functions; what they have in common lives here, once:

* the seeds a run derives from its own: :func:`derive_seed` (FNV-1a over named parts: replay chunks, generator
  steps, evaluation episodes, the same in every process) and :func:`epoch_seed` (an epoch's reseeding and its
  batch order, a linear formula kept so that earlier runs' random streams stay what they were);
* :func:`prepare_process`: flush denormals, the thread count, freed memory kept for reuse
  (:func:`keep_freed_memory`), and the library notices quietened;
* :func:`make_trainer`: a Lightning Trainer writing into a run folder, with what every run needs (the atomic
  checkpoint IO, ``last.ckpt`` every epoch, :class:`callbacks.guards.EpochSeed`, :class:`callbacks.guards.NaNGuard`,
  the config saved in every checkpoint, loggers chosen by config);
* :func:`run_command`: one exit-code policy: 0 done; 2 a usage or config error or a damaged run folder, refused
  before or while running with one line that says what to do; 1 a run that stopped on a non-finite loss;
  130 interrupted (Ctrl-C, or SIGTERM: a scheduler's stop, ``kill``, ``timeout``; the run resumes from its last
  checkpoint).

The resume key set is the same for both chapters (:data:`RESUME_KEYS`, checked by
:func:`configs.errors.check_resume_overrides`): what may change across a ``--resume`` is where and how fast a run
runs, never what it computes.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

from configs.errors import ConfigError, NonFiniteLossError, UsageError
from configs.integrity import DamagedFileError
from configs.run import RunFolder, make_loggers, quiet_library_notices, release_folders

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


# The keys a resumed run may change with --set, the same in both chapters: where and how fast it runs (the
# accelerator, threads, progress bar and worker counts), never what it computes.
RESUME_KEYS = frozenset({"trainer.accelerator", "trainer.threads", "trainer.progress_bar", "eval.workers",
                         "data.workers"})


# Lightning's precision names, and auto (:func:`resolve_precision`).
PRECISIONS = ("auto", "32-true", "32", "16-mixed", "bf16-mixed", "16-true", "bf16-true", "64-true", "64")


def native_bf16_cpu() -> bool:
    """Whether this CPU computes bfloat16 natively (AVX512-BF16 or AMX), where oneDNN runs it faster than float32."""
    import torch

    return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())


ACCELERATORS = ("auto", "cpu", "gpu", "cuda", "mps")


def check_accelerator(accelerator: str) -> None:
    """Refuse an accelerator Lightning does not know, or one this machine does not have, naming what it has.

    Raises:
        ConfigError: e.g. ``config key 'trainer.accelerator' is 'gpu', but this machine has no CUDA device``.
    """
    import torch

    if accelerator not in ACCELERATORS:
        raise ConfigError(f"config key 'trainer.accelerator' must be one of {', '.join(ACCELERATORS)}, got "
                          f"{accelerator!r}")
    mps = getattr(torch.backends, "mps", None)
    devices = {"gpu": torch.cuda.is_available(), "cuda": torch.cuda.is_available(),
               "mps": mps is not None and mps.is_available()}
    if not devices.get(accelerator, True):
        here = ", ".join(a for a in ACCELERATORS if devices.get(a, True))
        raise ConfigError(f"config key 'trainer.accelerator' is {accelerator!r}, but this machine has no "
                          f"{'MPS' if accelerator == 'mps' else 'CUDA'} device (here: {here})")


def on_cpu(accelerator: str) -> bool:
    """Whether ``trainer.accelerator`` trains on the CPU here (``auto`` without CUDA)."""
    import torch

    return accelerator == "cpu" or (accelerator == "auto" and not torch.cuda.is_available())


def resolve_precision(precision: str, *, accelerator: str) -> str:
    """``trainer.precision`` as Lightning takes it: ``auto`` is ``bf16-mixed`` where bfloat16 is native (a CUDA device
    that supports it, a CPU with AVX512-BF16 or AMX) and ``32-true`` elsewhere (emulated bfloat16 is about 10x slower
    on a CPU, ``benchmarks/cnn_speed.py``); any other value is kept. Both chapters resolve it once, when a run's
    config is made, so the run folder records the precision and a resume on another machine keeps it."""
    if precision != "auto":
        return precision
    import torch

    if on_cpu(accelerator):
        return "bf16-mixed" if native_bf16_cpu() else "32-true"
    return "bf16-mixed" if torch.cuda.is_available() and torch.cuda.is_bf16_supported() else "32-true"


def warn_emulated_bf16(precision: str, accelerator: str) -> None:
    """Warn where a bfloat16 precision will be emulated (a CPU without native bfloat16): it trains, slowly."""
    import warnings

    if "bf16" in str(precision) and on_cpu(accelerator) and not native_bf16_cpu():
        warnings.warn(f"trainer.precision={precision!r} on a CPU without native bfloat16 (AVX512-BF16 or AMX): it is "
                      "emulated and slower than 32-true here; set trainer.precision=32-true or auto", stacklevel=2)


def derive_seed(*parts: int | str) -> int:
    """A deterministic 31-bit seed from integers and strings (stable across processes, unlike ``hash``).

    Examples:
        >>> derive_seed(1, "epoch", 0) == derive_seed(1, "epoch", 0) != derive_seed(1, "epoch", 1)
        True
    """
    h = 1469598103934665603
    for p in parts:
        for byte in str(p).encode() + b"\x1f":
            h = ((h ^ byte) * 1099511628211) % (1 << 64)
    return h % (2**31 - 1)


EPOCH_STREAMS = {"epoch": 0, "batches": 17}


def epoch_seed(seed: int, epoch: int, stream: str = "epoch") -> int:
    """The seed of epoch ``epoch`` of run seed ``seed`` for ``stream``: ``"epoch"`` reseeds torch, numpy and random
    at the epoch's start (:class:`callbacks.guards.EpochSeed`), ``"batches"`` orders memory's batches.

    ``(seed * 1_000_003 + epoch * 7919 + offset) mod (2^31 - 1)``, the offset naming the stream.

    Examples:
        >>> epoch_seed(1, 0), epoch_seed(1, 1), epoch_seed(1, 0, "batches")
        (1000003, 1007922, 1000020)
    """
    if stream not in EPOCH_STREAMS:
        raise ValueError(f"epoch seed stream {stream!r}; accepted: {', '.join(EPOCH_STREAMS)}")
    return (int(seed) * 1_000_003 + int(epoch) * 7919 + EPOCH_STREAMS[stream]) % (2**31 - 1)


def prepare_process(threads: int | None) -> None:
    """What every run does first: flush denormal floats, set torch's threads (None: torch's default, one per
    physical core), keep freed memory for reuse (:func:`keep_freed_memory`), quieten notices.

    Adam's second moments of weights that stop getting gradient (dead ReLUs, unused one-hot columns) decay into
    denormal floats, which made each CPU optimizer step 10-15x slower after a few thousand steps; flushing them to
    zero changes nothing that matters.
    """
    import torch

    torch.set_flush_denormal(True)
    if threads:
        torch.set_num_threads(int(threads))
    keep_freed_memory()
    quiet_library_notices()


# The environment variable that leaves the C allocator as it is (``default``); ``keep`` (or unset) applies
# :func:`keep_freed_memory`.
MALLOC_ENV = "LONGHORIZON_MALLOC"
_M_TRIM_THRESHOLD, _M_MMAP_MAX = -1, -4  # glibc's mallopt parameters (malloc.h)
_KEPT = False  # whether keep_freed_memory applied in this process


def malloc_choice() -> str:
    """``LONGHORIZON_MALLOC`` checked: ``keep`` (also when unset) or ``default``.

    Raises:
        ConfigError: any other value, naming it and the accepted ones.
    """
    choice = os.environ.get(MALLOC_ENV, "keep").strip().lower() or "keep"
    if choice not in ("keep", "default"):
        raise ConfigError(f"environment variable {MALLOC_ENV} is {os.environ[MALLOC_ENV]!r}; accepted: keep "
                          "(the default: freed memory reused), default (the C library's own behaviour)")
    return choice


def keep_freed_memory() -> bool:
    """Make glibc's malloc keep freed memory in the process for the next allocation instead of returning it.

    By default glibc serves every allocation above its mmap threshold (at most 32 MB) with a fresh ``mmap`` and
    unmaps it when freed, so a CPU training step whose activations are hundreds of MB (the Nature CNN on a batch of
    84x84 frames) page-faults its whole working set in again at every step: a Mystery Path ``small`` step spent
    about as much time in the kernel as in its arithmetic. Serving them from the heap, and not trimming its top
    below 2 GB, makes the second step reuse the first one's pages. Only where memory comes from changes, never
    what is computed; the process keeps its peak heap (up to 2 GB above it) until it exits.
    ``benchmarks/malloc_speed.py`` measures it.

    Returns:
        Whether it was applied: not with ``LONGHORIZON_MALLOC=default``, nor where the C library is not glibc.

    Raises:
        ConfigError: ``LONGHORIZON_MALLOC`` set to something else than ``keep`` or ``default``.
    """
    if malloc_choice() == "default" or not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    global _KEPT
    _KEPT = bool(mallopt(_M_MMAP_MAX, 0)) and bool(mallopt(_M_TRIM_THRESHOLD, 2**31 - 1))
    return _KEPT


def release_freed_memory() -> bool:
    """Return the free pages of a heap that :func:`keep_freed_memory` holds to the system (glibc ``malloc_trim``).

    Kept memory makes a training step reuse the pages of the step before; with no trim, a heap that grew once (a
    long batch, validation, a rollout check) stays resident at that size to the end of the run. Runs call this once
    an epoch (:class:`callbacks.guards.ReleaseFreedMemory`): the pages free at that moment, anywhere in the heap, go
    back, and the next step faults in what it uses, once an epoch instead of at every step.

    Returns:
        Whether pages were released (False where memory is not kept, or nothing was free).
    """
    if not _KEPT:
        return False
    import ctypes

    return bool(ctypes.CDLL(None).malloc_trim(ctypes.c_size_t(0)))


def make_trainer(
    run: RunFolder,
    *,
    seed: int,
    config: Mapping[str, Any],
    loggers: Sequence[str] | None = None,
    callbacks: Sequence[Any] = (),
    checkpoints: Sequence[Any] = (),
    describe: Callable[[Any], str] | None = None,
    progress: bool = True,
    **trainer_kwargs: Any,
):
    """A Lightning Trainer writing into ``run``, with the callbacks and plugin every run has.

    Args:
        run: the run folder (checkpoints under ``run.checkpoints``, loggers under ``run.logs``).
        seed: the run seed (:class:`callbacks.guards.EpochSeed` reseeds every epoch from it).
        config: the resolved config; every checkpoint carries the run folder's ``config.yaml`` as written (this
            where there is none yet), so ``--resume`` can restore it from there when ``config.yaml`` is damaged.
        loggers: names from :data:`configs.run.LOGGERS` (None: CSV, and TensorBoard where installed).
        callbacks: the run's own callbacks, after the seed and the NaN guard, in order.
        checkpoints: extra checkpoint callbacks (e.g. the best one), before ``last.ckpt``'s.
        describe: where the run is, for the NaN guard's message.
        progress: show Lightning's progress bar.
        **trainer_kwargs: passed to :class:`lightning.pytorch.Trainer` (``max_epochs``, ``accelerator``, ...).
    """
    import lightning.pytorch as pl

    from callbacks.checkpoint import AtomicCheckpointIO, FlushLogs, SavedConfig, last_checkpoint_callback
    from callbacks.guards import EpochSeed, NaNGuard, ReleaseFreedMemory

    trainer_kwargs.setdefault("num_sanity_val_steps", 0)
    trainer_kwargs.setdefault("enable_model_summary", False)
    return pl.Trainer(
        logger=make_loggers(run, loggers),
        callbacks=[EpochSeed(seed), NaNGuard(describe=describe), ReleaseFreedMemory(), *callbacks,
                   SavedConfig(_saved_config(run, config)), FlushLogs(), *checkpoints,
                   last_checkpoint_callback(run.checkpoints)],
        plugins=[AtomicCheckpointIO()],
        enable_progress_bar=progress,
        default_root_dir=str(run.path),
        **trainer_kwargs,
    )


def _saved_config(run: RunFolder, config: Mapping[str, Any]) -> dict[str, Any]:
    """The config checkpoints carry: the run folder's ``config.yaml`` as written, else ``config``."""
    return run.load_config() if run.config_path.is_file() else dict(config)


def _interrupt_on_sigterm(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


@contextlib.contextmanager
def sigterm_interrupts() -> Iterator[None]:
    """While inside, SIGTERM stops the command as Ctrl-C does (raises KeyboardInterrupt); the handler before comes
    back on the way out. Only the main thread may set signal handlers: in any other it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _interrupt_on_sigterm)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _is_lightning_sigterm(err: SystemExit) -> bool:
    """Lightning's loops end a fit on SIGTERM with ``SIGTERMException``, a SystemExit of code 0."""
    return type(err).__name__ == "SIGTERMException"


def run_command(prog: str, body: Callable[[], int | None],
                explain: Callable[[DamagedFileError], str] | None = None,
                interrupted: str | Callable[[], str] = "interrupted; continue with --resume RUN_DIR") -> int:
    """Run a front door's ``body`` under the exit-code policy of the module docstring (library notices quietened
    first).

    Args:
        prog: the command's name, the prefix of its error lines (``lifelong.fit``).
        body: does the work; returns an exit code or None (0).
        explain: turns a damaged-file error into the line to print (what ``--resume`` would do about it).
        interrupted: the line printed on Ctrl-C or SIGTERM (how to go on), or what makes it when it is printed (the
            run folder is known only once the body has made it).
    """

    def stopped() -> str:
        return interrupted() if callable(interrupted) else interrupted

    quiet_library_notices()
    # SIGTERM stops a command as Ctrl-C does (one line, exit 130), not silently (its default) or with exit 0 (what
    # Lightning's loops make of it during a fit). Lightning's own handler, set during a fit, calls this one too.
    with sigterm_interrupts():
        try:
            malloc_choice()  # a bad LONGHORIZON_MALLOC is refused before a run folder is made
            code = body()
            sys.stdout.flush()  # a closed pipe shows here, inside the policy, not in the interpreter's exit
        except DamagedFileError as err:
            print(f"{prog}: error: {explain(err) if explain is not None else err}", file=sys.stderr)
            return EXIT_USAGE
        except UsageError as err:
            print(f"{prog}: error: {err}", file=sys.stderr)
            return EXIT_USAGE
        except NonFiniteLossError as err:
            print(f"{prog}: error: {err}", file=sys.stderr)
            return EXIT_FAILED
        except KeyboardInterrupt:
            print(f"\n{prog}: {stopped()}", file=sys.stderr)
            return EXIT_INTERRUPTED
        except SystemExit as err:
            # Lightning's Trainer turns Ctrl-C into sys.exit(1), and a SIGTERM it saw alone into SIGTERMException
            if isinstance(err.__context__, KeyboardInterrupt) or _is_lightning_sigterm(err):
                print(f"\n{prog}: {stopped()}", file=sys.stderr)
                return EXIT_INTERRUPTED
            raise
        except BrokenPipeError:  # the reader of the output went away (`| head`): stop quietly, as other tools do
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            return EXIT_OK
        finally:
            release_folders()  # the run folders it trained or resumed are free again (another process may go on)
    return EXIT_OK if code is None else int(code)


