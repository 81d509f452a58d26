"""The anonymous memory of a real memory run as it trains: where a run's heap grows, and what the release does.

Runs ``memory.run.run`` on a task's ``small`` config (rollout checks off) in a temporary run folder and prints this
process' anonymous resident memory (``RssAnon``) after every ``--every``-th training step, with the batch's
length, until ``--steps`` steps. Run it once as is (freed memory kept, released at every epoch's start) and once with
``LONGHORIZON_MALLOC=default`` to compare; ``--release-every N`` also gives the kept heap's free pages back after
every N-th step (``configs.kernel.release_freed_memory``), read before the release. Memory only: it times nothing.

Usage::

    python benchmarks/heap_probe.py --task mystery-path --steps 90 --every 10
    LONGHORIZON_MALLOC=default python benchmarks/heap_probe.py --steps 30 --every 5
    python benchmarks/heap_probe.py --steps 90 --every 10 --release-every 5
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path


def anonymous_mb() -> int:
    """This process' anonymous resident memory in MB (Linux)."""
    with open("/proc/self/status") as f:
        return int(next(line for line in f if line.startswith("RssAnon")).split()[1]) // 1024


class _Stop(Exception):
    pass


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="mystery-path", help="a memory task (its small preset)")
    p.add_argument("--method", default="attention-tuner", choices=("attention-tuner", "vanilla"))
    p.add_argument("--steps", type=int, default=90, help="training steps to watch")
    p.add_argument("--every", type=int, default=10, help="print every this many steps")
    p.add_argument("--release-every", type=int, default=0,
                   help="also release the kept heap's free pages after every this many steps (0: as runs do)")
    args = p.parse_args(argv)

    import lightning.pytorch as pl

    import memory.run
    from configs.kernel import release_freed_memory
    from configs.run import RunFolder
    from memory.config import build_config

    class Probe(pl.Callback):
        def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
            step = trainer.global_step
            if step % args.every == 1 or args.every == 1:
                print(f"step {step:4d}  epoch {trainer.current_epoch}  batch length {batch['observation'].shape[1]:4d}"
                      f"  anonymous memory {anonymous_mb()} MB", flush=True)
            if step >= args.steps:
                raise _Stop
            if args.release_every and step % args.release_every == 0:
                release_freed_memory()

    make_trainer = memory.run.make_trainer

    def with_probe(*a, **kw):
        kw["callbacks"] = [*kw.get("callbacks", []), Probe()]
        return make_trainer(*a, **kw)

    memory.run.make_trainer = with_probe
    cfg = build_config(task=args.task, method=args.method, preset="small",
                       overrides=["eval.every_n_epochs=0", "trainer.threads=1", "trainer.progress_bar=false"])
    print(f"{args.task} {args.method}, small; anonymous memory at the start {anonymous_mb()} MB", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        try:
            memory.run.run(cfg, RunFolder.create(Path(tmp) / "probe", prefix="probe"))
        except _Stop:
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
