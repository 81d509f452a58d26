"""``python -m memory.fit``: train the memory Transformer on a task, with AttentionTuner or vanilla, and evaluate it.

Presets are composed in order: ``configs/memory/base.yaml`` (the thesis' settings), ``tasks/<task>.yaml``,
``methods/<method>.yaml``, ``presets/<preset>.yaml`` (its ``per_task.<task>`` section last), then the flags
(``--annotated-fraction``, ``--annotation-noise``, ``--accelerator``) and ``--set key=value`` overrides. The resolved
config is saved in the run folder, and ``--resume RUN_DIR`` continues from it after a kill with the same results
(``--from-previous``: from an earlier checkpoint when a file of the run folder is damaged).

Run folder: ``config.yaml``, ``checkpoints/last.ckpt`` (every epoch, atomic; the one before it as ``last.prev.ckpt``;
``best.ckpt`` too with ``train.select=val-loss``), ``logs/`` (CSV, TensorBoard when
installed), ``metrics.json`` (success rate, held-out accuracy, settings), ``curves.png`` (success during training,
losses and held-out accuracy against the step) and ``attention.png`` (every head's learned
attention beside the expert matrix E, for a held-out trajectory).
"""


from __future__ import annotations

import argparse
import shlex
import sys
from typing import Any

from configs import RunFolder, UsageError, check_owned_overrides, resume_point, to_dict
from configs.cli import CommandParser
from configs.kernel import ACCELERATORS, RESUME_KEYS, run_command
from memory.config import DEFAULT_PRESET, PRESETS, MemoryConfig, accepted_tasks, build_config, resume_config
from memory.run import resume_hooks, run

COMMAND = "python -m memory.fit"
# The flags that set a config key (a --set of the same key beside one is refused).
FLAG_KEYS = {"annotated_fraction": "data.annotated_fraction", "annotation_noise": "data.annotation_noise",
             "accelerator": "trainer.accelerator"}

EXAMPLES = """\
examples:
  python -m memory.fit --task hallway --method attention-tuner --preset smoke
  python -m memory.fit --task hallway --method vanilla --preset small --seed 2 --run-dir runs/hallway-vanilla-2
  python -m memory.fit --task ordering --method vanilla --preset small --set train.epochs=60 --print-config
  python -m memory.fit --task hallway --method attention-tuner --preset small --annotated-fraction 0.01
  python -m memory.fit --task hallway --method attention-tuner --preset paper --annotation-noise 1.0 --accelerator gpu
  python -m memory.fit --task counting --method attention-tuner --preset small --set train.lr=3e-4 --set data.n=2000
  python -m memory.fit --resume runs/hallway-attention-tuner-small-1-20250101-120000 --set trainer.threads=2
  python -m memory.fit --resume runs/hallway-attention-tuner-small-1-20250101-120000 --from-previous

exit codes: 0 done, 1 the run stopped on a non-finite loss, 2 bad usage (unknown name, malformed config: the
message names the key; a damaged run-folder file: the message names it and what to do), 130 interrupted
"""




def parser() -> argparse.ArgumentParser:
    p = CommandParser(
        prog="python -m memory.fit",
        description="Train a causal Transformer by imitation on a memory task (LTMB: hallway, ordering, counting; "
        "Memory Gym: mortar-mayhem, mystery-path, searing-spotlights), with the AttentionTuner memory loss "
        "(--method attention-tuner, lam 10) or without it (--method vanilla, lam 0), then measure its success rate "
        "by rollouts. Presets: smoke (a minute or two, for tests), small (about an hour a run on one CPU core; two "
        "at a time on 2 cores), paper (the thesis' sizes; for a GPU).",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--task", help=" | ".join(accepted_tasks()) + " (Memory Gym tasks need memory-gym, see README)")
    p.add_argument("--method", help="attention-tuner | vanilla")
    p.add_argument("--preset", default=None, help=f"{' | '.join(PRESETS)} (default: {DEFAULT_PRESET})")
    p.add_argument("--seed", type=int, default=None,
                   help="run seed: weights, shuffling, evaluation episodes (default 1)")
    p.add_argument("--run-dir", default=None,
                   help="the run folder to create (default runs/<task>-<method>-<preset>-<seed>-<time>)")
    p.add_argument("--resume", metavar="RUN_DIR", default=None,
                   help="continue a killed run from its last checkpoint, with its saved config (only --accelerator "
                        f"and --set of {', '.join(sorted(RESUME_KEYS))} may change)")
    p.add_argument("--from-previous", action="store_true",
                   help="with --resume: when a file of the run folder is damaged (cut short by a full disk or a "
                        "stopped copy), move it to RUN_DIR/set-aside/ and continue from the newest earlier checkpoint "
                        "that does without it (last.prev.ckpt), restoring config.yaml from the checkpoint; without it "
                        "such a run is refused, naming the file")
    p.add_argument("--annotated-fraction", type=float, default=None, metavar="F",
                   help="keep pairs on only this fraction of trajectories (0..1; thesis ablation: 0.001..1)")
    p.add_argument("--annotation-noise", type=float, default=None, metavar="SIGMA",
                   help="perturb p of every pair by rounded Gaussian noise of this std (data.noise_q=true: q too)")
    p.add_argument("--accelerator", default=None,
                   help=f"Lightning accelerator: {' | '.join(ACCELERATORS)} (default auto)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override any config key, e.g. --set train.lr=1e-3 --set data.env_kwargs.length=5")
    p.add_argument("--print-config", action="store_true",
                   help="print the resolved config of the run, as its config.yaml will hold it, after every check a "
                        "run makes before it starts; then exit without running")
    return p


def new_run_config(args: argparse.Namespace) -> MemoryConfig:
    """The config of the new run the command line ``args`` asks for, after every check a run makes before it starts.

    Raises:
        UsageError: a missing or unknown name, a flag and a ``--set`` of the same key, a malformed config.
    """
    if not args.task or not args.method:
        raise UsageError("--task and --method are required (or --resume RUN_DIR); see --help")
    extra: dict[str, Any] = {}
    for flag, key in FLAG_KEYS.items():
        value = getattr(args, flag)
        if value is not None:
            section, name = key.split(".")
            extra.setdefault(section, {})[name] = value
    check_owned_overrides(args.overrides, {key: f"--{flag.replace('_', '-')} sets it too; give one of the two"
                                           for flag, key in FLAG_KEYS.items() if getattr(args, flag) is not None})
    return build_config(task=args.task, method=args.method, preset=args.preset or DEFAULT_PRESET,
                        seed=1 if args.seed is None else args.seed, overrides=args.overrides, extra=extra)


def check_arguments(argv: list[str]) -> list[dict]:
    """Refuse a new run's command line as ``python -m memory.fit`` would, without running it (the experiments
    harness checks a table's runs with it before any starts).

    Returns:
        the config of the run it would start, as its ``config.yaml`` would hold it.

    Raises:
        UsageError: what the command would refuse, in its words.
    """
    try:
        args = parser().parse_args(argv)
    except SystemExit:
        raise UsageError(f"memory.fit does not take {' '.join(argv)!r} (see python -m memory.fit --help)") from None
    return [to_dict(new_run_config(args))]


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    folder: list[RunFolder] = []

    def body() -> int:
        if args.from_previous and not args.resume:
            raise UsageError("--from-previous goes with --resume RUN_DIR (it picks an earlier resume point)")
        if args.resume and args.print_config:
            raise UsageError("--print-config shows a new run's config; a run folder's is its config.yaml")
        if args.resume:
            given = [f for f in ("task", "method", "preset", "seed", "run_dir", "annotated_fraction",
                                 "annotation_noise") if getattr(args, f) is not None]
            if given:
                raise UsageError(f"--resume takes the config saved in the run folder; drop "
                                 f"{', '.join('--' + g.replace('_', '-') for g in given)}")
            run_dir = RunFolder.open(args.resume, chapter="memory")
            saved, _ = resume_point(run_dir, from_previous=args.from_previous, command=COMMAND,
                                    **resume_hooks(run_dir))  # a damaged file is refused, finished run or not
            if run_dir.metrics_path.is_file() and not args.from_previous:  # finished: its evaluation is not redone
                print(f"memory.fit: {run_dir.path} has finished; its metrics are in {run_dir.metrics_path}",
                      file=sys.stderr)
                return 0
            cfg = resume_config(saved, args.overrides, accelerator=args.accelerator)
            resume = True
        else:
            cfg = new_run_config(args)
            if args.print_config:
                print(RunFolder.config_text(to_dict(cfg)), end="")
                return 0
            run_dir = RunFolder.create(args.run_dir, prefix=f"{cfg.task}-{cfg.method}-{cfg.preset}-{cfg.seed}")
            run_dir.save_config(to_dict(cfg))
            resume = False
        folder[:] = [run_dir]
        print(f"memory.fit: run folder {run_dir.path}", file=sys.stderr)
        metrics = run(cfg, run_dir, resume=resume)
        held_out = "none held out" if metrics["val_acc"] is None else f"{metrics['val_acc']:.3f}"
        print(f"memory.fit: success rate {metrics['success_rate']:.3f} over {metrics['eval']['trials']} trials, "
              f"held-out accuracy {held_out}, metrics in {run_dir.metrics_path}", file=sys.stderr)
        return 0

    def explain(err) -> str:  # a damaged file found during the run: with what --resume would do about it
        if err.advice or not folder:
            return str(err)
        from configs.resume import plan_resume

        plan = plan_resume(folder[0], **resume_hooks(folder[0]))
        return str(plan.refusal(COMMAND) if plan.damaged else err)

    def interrupted() -> str:
        return f"interrupted; continue with --resume {shlex.quote(str(folder[0].path)) if folder else 'RUN_DIR'}"

    return run_command("memory.fit", body, explain=explain, interrupted=interrupted)


if __name__ == "__main__":
    raise SystemExit(main())
