"""Training and evaluating the memory Transformer as library functions: :func:`run` trains a config into a run
folder, measures its success rate by rollouts, plots and writes ``metrics.json``.

``python -m memory.fit`` is the argparse shell over it; the Trainer, seeds and exit codes come from the run kernel
both chapters share (:mod:`configs.kernel`).

Run folder: ``config.yaml``, ``checkpoints/last.ckpt`` (every epoch, atomic; the one before it as ``last.prev.ckpt``;
``best.ckpt`` too with ``train.select=val-loss``), ``logs/`` (CSV, TensorBoard when installed), ``metrics.json``
(success rate, held-out accuracy, settings), ``curves.png`` (success during training, losses and held-out accuracy
against the step) and ``attention.png`` (every head's learned attention beside the expert matrix E, for a held-out
trajectory).
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

from configs import RunFolder, to_dict
from configs.kernel import epoch_seed, make_trainer, prepare_process, resolve_precision, warn_emulated_bf16
from memory.config import SELECT_MONITOR, MemoryConfig, cache_budget


class SeededBatchSampler:
    """Shuffled batches whose order depends only on ``(seed, epoch)``.

    Lightning creates (and prefetches from) the training iterator before it calls ``set_epoch`` and before
    ``on_train_epoch_start``, so a sampler drawing from the global RNG, or reading its epoch from ``set_epoch``
    alone, would shuffle the first epoch after a resume differently. This one takes its epoch from ``start_epoch``
    (the resumed epoch), counts epochs itself, and checks that Lightning agrees.
    """

    def __init__(self, indices, *, batch_size: int, seed: int, start_epoch: int = 0) -> None:
        import torch

        self.indices = torch.as_tensor(indices, dtype=torch.long)
        self.batch_size, self.seed = int(batch_size), int(seed)
        self.next_epoch = int(start_epoch)
        self.started: int | None = None  # the epoch of the iteration begun last
        self.sampler = self  # Lightning calls set_epoch on batch_sampler.sampler

    def set_epoch(self, epoch: int) -> None:
        if self.started == epoch:
            return  # the iterator of this epoch was made (and prefetched from) before Lightning said so
        if self.started is not None and self.started != epoch - 1:
            raise RuntimeError(f"sampler shuffled for epoch {self.started} but Lightning runs epoch {epoch}")
        self.next_epoch = int(epoch)

    def __len__(self) -> int:
        return -(-len(self.indices) // self.batch_size)

    def __iter__(self):
        import torch

        epoch = self.started = self.next_epoch
        self.next_epoch += 1
        gen = torch.Generator().manual_seed(epoch_seed(self.seed, epoch, "batches"))
        order = self.indices[torch.randperm(len(self.indices), generator=gen)]
        for i in range(0, len(order), self.batch_size):
            yield order[i : i + self.batch_size].tolist()


def _ckpt_next_epoch(path: Path) -> int:
    from configs.integrity import read_torch

    ckpt = read_torch(path)
    return int(ckpt["loops"]["fit_loop"]["epoch_progress"]["current"]["processed"])


def _best_score(ckpt: dict[str, Any]) -> float | None:
    """The best ``val/loss_il`` a checkpoint's best-checkpoint callback had seen (None: none, or no such callback)."""
    state = next((v for k, v in (ckpt.get("callbacks") or {}).items() if SELECT_MONITOR in k), {})
    score = state.get("best_model_score")
    return None if score is None else float(score)


def resume_hooks(run_dir: RunFolder) -> dict[str, Any]:
    """How ``--resume`` checks a memory run folder (:func:`configs.resume.plan_resume`).

    With ``train.select=val-loss`` a checkpoint needs ``best.ckpt`` unless a later epoch beat its best score (the
    newest checkpoint's best is lower): resuming from it redoes that epoch, which writes ``best.ckpt`` again.
    """
    best = run_dir.checkpoints / "best.ckpt"

    def selects_best(config: Any) -> bool:
        return (config.get("train") or {}).get("select") == "val-loss"

    def needs(config: Any, ckpt: Any, newest: Any) -> list[Path]:
        score = _best_score(ckpt)
        return [best] if selects_best(config) and score is not None and score == _best_score(newest) else []

    return {"needs": needs, "scan": lambda config: [best] if selects_best(config) and best.exists() else []}


def prepare_data(cfg: MemoryConfig, *, progress: bool | str = True):
    """The dataset of a config, with its ablations applied, and a record of what was done."""
    from memory.data.ablations import keep_annotated_fraction, perturb_pairs
    from memory.data.generation import generate_dataset

    ds = generate_dataset(
        cfg.task, n=cfg.data.n, seed=cfg.data.seed, env_kwargs=cfg.data.env_kwargs, workers=cfg.data.workers,
        cache_dir=cfg.data.cache_dir, progress=progress,
    )
    original = ds
    info: dict[str, Any] = {"dataset": str(ds.root), "dataset_checksum": ds.manifest.get("checksum"),
                            "trajectories": len(ds), "mean_length": float(ds.lengths.float().mean()),
                            "max_length": ds.max_length}
    if cfg.data.annotated_fraction < 1.0:
        if cfg.data.annotated_fraction == 0.0:
            ds = ds.with_pairs(ds.pairs[:0], ds.annotated & False)
            realised = 0.0
        else:
            ds, realised = keep_annotated_fraction(ds, cfg.data.annotated_fraction, seed=cfg.data.seed + 101)
        info["annotated_fraction_realised"] = realised
    else:
        info["annotated_fraction_realised"] = float(ds.annotated.float().mean())
    if cfg.data.annotation_noise > 0:
        ds, stats = perturb_pairs(ds, cfg.data.annotation_noise, seed=cfg.data.seed + 202, perturb_q=cfg.data.noise_q)
        info["annotation_noise_stats"] = stats
    return ds, original, info


CALIBRATION_EPISODES = 32  # training demonstrations a score="key" cache budget takes its recall queries from


def with_recall_queries(budgets, model, cfg: MemoryConfig, ds: Any = None) -> list:
    """``budgets`` (None entries allowed) with the recall queries of ``model`` on each whose score is ``key``.

    The queries come from the run's own training demonstrations (``ds``, else the config's dataset, annotation
    ablations applied, so a run trained on noisy or partial pairs is scored by those): the first
    :data:`CALIBRATION_EPISODES` annotated episodes of the training split, a few at a time, read once for every
    budget. No evaluation episode is read.
    """
    keyed = [b for b in budgets if b is not None and b.policy == "attention" and b.score == "key"]
    if not keyed:
        return list(budgets)
    from memory.cache import recall_queries

    if ds is None:
        ds, _, _ = prepare_data(cfg, progress=False)
    train_idx, _ = ds.split(cfg.data.val_fraction, seed=cfg.data.seed + 7)
    chosen = [int(i) for i in train_idx if bool(ds.annotated[int(i)])][:CALIBRATION_EPISODES]
    if not chosen:
        raise ValueError("cache score 'key' takes its recall queries from the run's annotated training "
                         f"demonstrations, and it has none (data.annotated_fraction = {cfg.data.annotated_fraction})")
    heads: dict[int, set[int]] = {}  # every keyed budget's scoring heads, in one pass
    for b in keyed:
        for layer, hs in b.scoring_heads(model.n_layers, model.n_heads).items():
            heads.setdefault(layer, set()).update(hs)
    device = next(model.parameters()).device
    batches = (ds.collate(chosen[i: i + 4]).to(device) for i in range(0, len(chosen), 4))
    was_training = model.training
    model.eval()
    try:
        queries = recall_queries(model, batches, {layer: tuple(sorted(hs)) for layer, hs in heads.items()})
    finally:
        model.train(was_training)
    return [b.with_queries(queries) if b in keyed else b for b in budgets]


def _env_max_steps(cfg: MemoryConfig) -> int:
    from memory.data.tasks import make_task_env

    env = make_task_env(cfg.task, **cfg.data.env_kwargs)
    try:
        return int(getattr(env.unwrapped, "max_steps", 0)) or 1024
    finally:
        env.close()


def build_module(cfg: MemoryConfig, ds: Any, *, max_steps: int):
    """The LightningModule a run of ``cfg`` trains on dataset ``ds`` (its model sized by the config, its embedder by
    the task, its positional table ``max_steps`` long); its weights are drawn from torch's global RNG."""
    from memory.data.tasks import TASKS
    from memory.module import MemoryImitation

    spec = {"kind": TASKS[cfg.task].embedder, "num_actions": ds.num_actions, "obs_shape": list(ds.obs_shape),
            "d_model": cfg.model.d_model, "n_layers": cfg.model.n_layers, "n_heads": cfg.model.n_heads,
            "d_ff": cfg.model.d_ff, "dropout": cfg.model.dropout, "max_steps": max_steps}
    tuner = dataclasses.asdict(cfg.tuner)
    tuner["layers"] = tuple(tuner["layers"])
    return MemoryImitation(model=spec, tuner=tuner, lr=cfg.train.lr, betas=tuple(cfg.train.betas),
                           eps=cfg.train.eps, weight_decay=cfg.train.weight_decay, lr_schedule=cfg.train.lr_schedule)


def run(cfg: MemoryConfig, run_dir: RunFolder, *, resume: bool = False) -> dict[str, Any]:
    """Train, evaluate, plot and write ``metrics.json``; returns the metrics."""
    import lightning.pytorch as pl
    import torch
    from torch.utils.data import DataLoader

    from callbacks.checkpoint import best_checkpoint_callback
    from memory.rollout import eval_seeds, evaluate

    prepare_process(cfg.trainer.threads)
    started = time.time()
    # resolved when the config was made; a run folder saved before then may still say auto
    precision = resolve_precision(cfg.trainer.precision, accelerator=cfg.trainer.accelerator)
    warn_emulated_bf16(precision, cfg.trainer.accelerator)
    interactive = sys.stderr.isatty() if cfg.trainer.progress_bar is None else cfg.trainer.progress_bar
    ds, original, data_info = prepare_data(cfg, progress=True if interactive else "lines")
    train_idx, val_idx = ds.split(cfg.data.val_fraction, seed=cfg.data.seed + 7)
    max_steps = cfg.model.max_steps or max(_env_max_steps(cfg), ds.max_length)
    pl.seed_everything(cfg.seed, workers=False, verbose=False)
    module = build_module(cfg, ds, max_steps=max_steps)
    spec = module.model_spec
    ckpt = run_dir.last_checkpoint() if resume else None
    start_epoch = _ckpt_next_epoch(ckpt) if ckpt is not None else 0
    sampler = SeededBatchSampler(train_idx, batch_size=cfg.train.batch_size, seed=cfg.seed, start_epoch=start_epoch)
    # Each DataLoader draws a base seed when its iterator is made; its own generator keeps that draw off the global
    # RNG, whose state EpochSeed sets (Lightning makes the first iterator after a resume before on_train_epoch_start).
    train_loader = DataLoader(list(range(len(ds))), batch_sampler=sampler, collate_fn=ds.collate,
                              generator=torch.Generator().manual_seed(cfg.seed))
    val_batches = [val_idx[i : i + cfg.train.batch_size].tolist() for i in range(0, len(val_idx), cfg.train.batch_size)]
    val_loader = (DataLoader(val_batches, batch_size=None, collate_fn=ds.collate,
                             generator=torch.Generator().manual_seed(cfg.seed)) if len(val_idx) else None)
    from callbacks.checkpoint import RunClock

    clock = RunClock(started=started)
    callbacks: list[Any] = [clock]
    if cfg.eval.every_n_epochs > 0:
        from callbacks.memory_eval import RolloutSuccess

        callbacks.append(RolloutSuccess(task=cfg.task, env_kwargs=cfg.data.env_kwargs,
                                        seeds=eval_seeds(cfg.seed, cfg.eval.trials_during_training),
                                        every_n_epochs=cfg.eval.every_n_epochs, wave=cfg.eval.wave))
    epochs = cfg.epochs()
    if not interactive:  # a background log gets a line an epoch instead of the progress bar
        from callbacks.memory_eval import EpochLine

        callbacks.append(EpochLine(epochs=epochs, clock=clock.elapsed))
    trainer = make_trainer(
        run_dir,
        seed=cfg.seed,
        config=to_dict(cfg),
        loggers=cfg.trainer.loggers,
        callbacks=callbacks,
        checkpoints=[best_checkpoint_callback(run_dir.checkpoints, SELECT_MONITOR)] if cfg.train.select == "val-loss"
        else [],
        progress=interactive,
        max_epochs=epochs,
        accelerator=cfg.trainer.accelerator,
        devices=1,
        precision=precision,
        check_val_every_n_epoch=cfg.train.val_every_n_epochs,
        log_every_n_steps=cfg.train.log_every_n_steps,
        gradient_clip_val=cfg.train.gradient_clip_val,
        deterministic=False,
    )
    train_started = time.time()
    trainer.fit(module, train_dataloaders=train_loader, val_dataloaders=val_loader,
                ckpt_path=str(ckpt) if ckpt is not None else None)
    train_seconds = time.time() - train_started
    run_seconds_at_fit_end, fit_ended = clock.elapsed(), time.time()
    selected = {"by": cfg.train.select, "step": int(trainer.global_step)}
    last_weights = None
    if cfg.train.select == "val-loss":
        # the thesis' protocol evaluates the final weights: they are evaluated too, beside the selected ones
        last_weights = {k: v.detach().cpu().clone() for k, v in module.model.state_dict().items()}
        selected.update(load_best(module, run_dir.checkpoints / "best.ckpt"))
    # Final numbers are recomputed from the evaluated weights (the last, or best.ckpt's), so they are the same
    # whether or not the run was resumed.
    module.eval()
    final_val: dict[str, float] = {}
    if val_loader is not None:
        # A Trainer of its own, without loggers: the last epoch's validation row is in metrics.csv already.
        validator = pl.Trainer(accelerator=cfg.trainer.accelerator, devices=1, precision=precision, logger=False,
                               enable_progress_bar=False, enable_model_summary=False, enable_checkpointing=False)
        results = validator.validate(module, dataloaders=val_loader, verbose=False)
        final_val = {k: float(v) for k, v in results[0].items()} if results else {}
    eval_started = time.time()
    model = module.model.cpu() if cfg.eval.workers != 0 else module.model
    seeds, budget = eval_seeds(cfg.seed, cfg.eval.trials), cache_budget(cfg)

    def rollouts(weights: dict[str, Any], model: Any = None) -> dict[str, Any]:  # the same trials for all weights
        scorer = model
        if budget is not None and budget.score == "key" and scorer is None:  # the recall queries of these weights
            from memory.module import build_policy

            scorer = build_policy(spec)
            scorer.load_state_dict(weights)
        scored = with_recall_queries([budget], scorer, cfg, ds)[0] if scorer is not None else budget
        return evaluate(spec, weights, task=cfg.task, env_kwargs=cfg.data.env_kwargs, seeds=seeds,
                        workers=cfg.eval.workers, wave=cfg.eval.wave, progress=True if interactive else "lines",
                        model=model, budget=scored)

    result = rollouts(model.state_dict(), model)
    final = None
    if last_weights is not None:
        result_last = rollouts(last_weights)
        final = {"success_rate": result_last["success_rate"], "eval": result_last, "step": int(trainer.global_step)}
    eval_seconds = time.time() - eval_started
    plot_path = curves_path = None
    if cfg.plots:
        from memory.plots import plot_curves

        plot_path = plot_sample(module, original, val_idx if len(val_idx) else train_idx, cfg, run_dir.path)
        marks = ({f"evaluated weights (step {selected['step']})": selected["step"]}
                 if cfg.train.select != "last" else None)
        curves_path = plot_curves({cfg.method: run_dir.path}, run_dir.path / "curves.png",
                                  title=f"{cfg.task}, {cfg.method}, {cfg.preset} preset, seed {cfg.seed}", marks=marks)
    metrics = {
        "success_rate": result["success_rate"],
        "eval": result,
        "val_acc": final_val.get("val/acc"),
        "val_acc_memory": final_val.get("val/acc_memory"),
        "val_loss_il": final_val.get("val/loss_il"),
        "val_loss_memory": final_val.get("val/loss_memory"),
        "epochs": epochs,
        "global_steps": int(trainer.global_step),
        "precision": precision,
        "selected": selected,
        "final": final,  # train.select=val-loss: the final weights' evaluation on the same trials
        "settings": {"task": cfg.task, "method": cfg.method, "preset": cfg.preset, "seed": cfg.seed,
                     "lam": cfg.tuner.lam, "annotated_fraction": cfg.data.annotated_fraction,
                     "annotation_noise": cfg.data.annotation_noise, "env_kwargs": cfg.data.env_kwargs,
                     "model": spec, "train_trajectories": len(train_idx), "val_trajectories": len(val_idx),
                     **data_info},
        # total_seconds: every process of the run (each up to its last checkpoint, this one to its end);
        # train_seconds: this process's training alone.
        "timing": {"train_seconds": train_seconds, "eval_seconds": eval_seconds,
                   "total_seconds": run_seconds_at_fit_end + (time.time() - fit_ended), "processes": clock.processes,
                   "resumed": bool(resume and ckpt is not None)},
        "attention_plot": str(plot_path) if plot_path else None,
        "curves_plot": str(curves_path) if curves_path else None,
    }
    run_dir.write_metrics(metrics)
    return metrics


def load_best(module, path: Path) -> dict[str, Any]:
    """Load the weights of ``best.ckpt`` (train.select=val-loss) into ``module``; returns their step and score.

    Raises:
        FileNotFoundError: no best checkpoint (the run never validated), naming the path.
        DamagedFileError: the best checkpoint cannot be read.
    """
    from configs.integrity import read_torch

    if not path.is_file():
        raise FileNotFoundError(f"train.select is 'val-loss' but there is no best checkpoint at {path} "
                                f"(no validation epoch ran)")
    ckpt = read_torch(path)
    module.load_state_dict(ckpt["state_dict"])
    state = next((v for k, v in ckpt.get("callbacks", {}).items() if SELECT_MONITOR in k), {})
    score = state.get("best_model_score")
    return {"step": int(ckpt["global_step"]), "epoch": int(ckpt["epoch"]),
            SELECT_MONITOR: float(score) if score is not None else None}


def plot_sample(module, ds, indices, cfg: MemoryConfig, folder: Path) -> Path:
    """Draw every head's attention on a held-out annotated trajectory beside its E (``attention.png``)."""

    from memory.plots import expert_of, plot_attention

    candidates = [int(i) for i in indices if bool(ds.annotated[int(i)]) and len(ds.pairs_of(int(i)))]
    i = candidates[0] if candidates else int(indices[0])
    batch = ds.collate([i])
    maps = module.attention_maps(batch.to(module.device))
    length = int(ds.lengths[i])
    expert = expert_of(ds.pairs_of(i), length, self_pairs=cfg.tuner.self_pairs, recall=cfg.tuner.recall or ds.recall)
    title = f"{cfg.task}, {cfg.method} (lam {cfg.tuner.lam:g}), seed {cfg.seed}: trajectory {i}, {length} steps"
    return plot_attention({k: v[0] for k, v in maps.items()}, expert, length=length,
                          path=folder / "attention.png", title=title)

