"""Rollouts after each bucket (and once before the first), the success matrix, and the run's final metrics.

Row 0 of the success matrix is the learner before training (forward transfer needs ``s_i(0)``), row ``b`` the
learner after bucket ``b``. Every task of the benchmark is rolled out ``episodes`` times with fresh goals from
seeds derived from the run seed and the row, so a resumed run evaluates exactly what the uninterrupted run did.
The matrix lives in this callback's ``state_dict`` (it survives resume); after each row the callback logs per-task
success through the Lightning loggers and rewrites ``success_matrix.csv`` and ``success_matrix.png``; after the
last row it writes ``metrics.json`` with :func:`lifelong.metrics.cw_metrics`.

It also keeps the run's wall clock: ``timing.json`` holds the seconds spent up to each row (training, replay,
generator and evaluation together) and in all. A resumed run goes on from the seconds saved in its last
checkpoint, so the time between a process's last checkpoint and its kill (work that is redone) is not counted.

A strategy may make each stream position a column of its own (``Strategy.eval_columns``: PackNet on CW20, N = 20);
the matrix then has one column per position, each rolled out inside that strategy's ``eval_position_context``, and
the metrics treat the positions as the tasks.

Under DDP every rank rolls out its share of the episodes (``shard=(rank, world_size)``) and the shares are
gathered; only rank 0 writes files.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import numpy as np
import torch

from callbacks.plots import plot_success_heatmap, write_success_csv
from lifelong.data import derive_seed
from lifelong.learner import Learner
from lifelong.metrics import metrics_by_columns, position_columns
from lifelong.strategy import EvalColumn, StreamCallback, StreamDispatcher
from lifelong.stream import Stream, StreamBucket


class EvaluationCallback(StreamCallback):
    """Keeps the success matrix of a run and writes its tables, heatmap and metrics.

    Args:
        stream: the run's stream (rows: ``num_buckets + 1``; columns: its tasks).
        episodes: episodes per task and row.
        max_steps: episode horizon.
        seed: the run seed (evaluation seeds derive from it and the row).
        workers: rollout worker processes per rank (None: the cores divided among local ranks).
        run_dir: where ``success_matrix.csv``/``.png`` and ``metrics.json`` go (None: nothing written).
        reference: single-task reference success per task (forward transfer), or None when missing.
        reference_note: said in ``metrics.json`` when the reference is missing.
        before_first: evaluate row 0.
        extra_metrics: merged into ``metrics.json`` (run description).
    """

    order = 100

    def __init__(
        self,
        *,
        stream: Stream,
        episodes: int,
        max_steps: int,
        seed: int,
        workers: int | None = None,
        run_dir: str | Path | None = None,
        reference: Sequence[float] | None = None,
        reference_note: str = "",
        before_first: bool = True,
        extra_metrics: Mapping[str, Any] | None = None,
    ) -> None:
        self.stream = stream
        self.episodes = int(episodes)
        self.max_steps = int(max_steps)
        self.seed = int(seed)
        self.workers = workers
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self.reference = list(reference) if reference is not None else None
        self.reference_note = reference_note
        self.before_first = before_first
        self.extra_metrics = dict(extra_metrics or {})
        self.matrix = np.full((stream.num_buckets + 1, stream.num_tasks), np.nan)
        self.columns: tuple[EvalColumn, ...] | None = None  # set in setup when a strategy evaluates positions
        self._pool = None
        self._started = time.time()  # this process
        self._elapsed_before = 0.0  # seconds of the run's earlier processes, up to their last checkpoint
        self._processes = 1
        self.row_elapsed: list[float | None] = [None] * (stream.num_buckets + 1)  # run seconds when each row was done

    def elapsed(self) -> float:
        """Wall seconds of this run so far, over all its processes (see the module docstring)."""
        return self._elapsed_before + (time.time() - self._started)

    def setup(self, trainer: pl.Trainer, pl_module: pl.LightningModule, stage: str) -> None:
        """Take the strategies' position columns, if one defines them (before a checkpoint's matrix is loaded)."""
        columns = position_columns(StreamDispatcher.strategies(trainer), self.stream)
        if columns != self.columns:
            self.columns = columns
            width = len(columns) if columns is not None else self.stream.num_tasks
            self.matrix = np.full((self.stream.num_buckets + 1, width), np.nan)

    @property
    def column_names(self) -> list[str]:
        """The success matrix's column labels (the tasks, or the strategy's position columns)."""
        if self.columns is not None:
            return [c.name for c in self.columns]
        return list(self.stream.task_names)

    # -- rollouts ---------------------------------------------------------------------------------------------
    def _get_pool(self, trainer: pl.Trainer):
        from envs.metaworld import EvalPool

        if self._pool is None or self._pool.closed:
            local = max(1, trainer.world_size // max(1, trainer.num_nodes))
            workers = self.workers or max(1, (os.cpu_count() or 1) // local)
            self._pool = EvalPool(workers=workers)
        return self._pool

    def evaluate_row(self, trainer: pl.Trainer, learner: Learner, row: int) -> np.ndarray:
        """Success rate of every task for one row (all ranks take part; every rank gets the gathered result)."""
        pool = self._get_pool(trainer)
        tasks = list(self.stream.task_names)
        seed = derive_seed(self.seed, "eval", row)
        shard = (trainer.global_rank, trainer.world_size) if trainer.world_size > 1 else None
        strategies = StreamDispatcher.strategies(trainer)
        per_task = any(s.task_specific_eval for s in strategies)
        if self.columns is not None:
            groups = [[j] for j in range(len(self.columns))]
        else:
            groups = [[k] for k in range(len(tasks))] if per_task else [list(range(len(tasks)))]
        result = np.full((self.matrix.shape[1], self.episodes), np.nan)
        was = learner.training
        learner.eval()
        for group in groups:
            with contextlib.ExitStack() as stack:
                if self.columns is not None:
                    col = self.columns[group[0]]
                    ids = [col.task]
                    for s in strategies:
                        stack.enter_context(s.eval_position_context(learner, col.task, col.position))
                else:
                    ids = group
                    if per_task:
                        for s in strategies:
                            stack.enter_context(s.eval_context(learner, group[0]))
                result[group] = pool.evaluate(
                    learner.act, tasks=[tasks[k] for k in ids], task_ids=ids, episodes=self.episodes,
                    max_steps=self.max_steps, seed=seed, shard=shard,
                )
        learner.train(was)
        if trainer.world_size > 1:
            from envs.metaworld import merge_shards

            gathered = trainer.strategy.all_gather(torch.from_numpy(result))
            result = merge_shards([g.numpy() for g in gathered.cpu()])
        return result.mean(axis=1)

    def _record(self, trainer: pl.Trainer, learner: Learner, row: int) -> None:
        if not np.isnan(self.matrix[row]).any():
            return  # already evaluated (an event re-run after resume): keep the recorded row
        self.matrix[row] = self.evaluate_row(trainer, learner, row)
        self.row_elapsed[row] = self.elapsed()
        # Loggers directly: this may run inside train_dataloader, where LightningModule.log is not allowed.
        logs = {f"success/{name}": float(self.matrix[row, k]) for k, name in enumerate(self.column_names)}
        logs["success/average"] = float(self.matrix[row].mean())
        logs["success/row"] = float(row)
        for logger in trainer.loggers:
            logger.log_metrics(logs, step=trainer.global_step)
            logger.save()  # the matrix rows are few and precious: flush them now
        if trainer.is_global_zero:
            label = "before training" if row == 0 else f"after bucket {row}"
            cells = " ".join(f"{v:.2f}" for v in self.matrix[row])
            print(f"[lifelong] success {label}: average {self.matrix[row].mean():.3f} | {cells}", flush=True)
        if trainer.is_global_zero and self.run_dir is not None:
            write_success_csv(self.run_dir / "success_matrix.csv", self.matrix, self.column_names)
            plot_success_heatmap(
                self.run_dir / "success_matrix.png", self.matrix, self.column_names,
                title=f"{self.stream.name}: success rate s_i(t)",
            )
            self.write_timing()
        if row == self.stream.num_buckets:
            self.write_metrics(trainer)

    # -- events -----------------------------------------------------------------------------------------------
    def on_bucket_start(self, trainer: pl.Trainer, learner: Learner, bucket_index: int, bucket: StreamBucket) -> None:
        if bucket_index == 0 and self.before_first:
            self._record(trainer, learner, 0)

    def on_bucket_end(self, trainer: pl.Trainer, learner: Learner, bucket_index: int, bucket: StreamBucket) -> None:
        self._record(trainer, learner, bucket_index + 1)

    def on_fit_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self.close()

    def on_exception(self, trainer: pl.Trainer, pl_module: pl.LightningModule, exception: BaseException) -> None:
        self.close()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.close()
            self._pool = None

    # -- metrics ----------------------------------------------------------------------------------------------
    def metrics(self) -> dict[str, Any]:
        """Continual World metrics of the filled matrix (row 0 filled with NaN-free zeros if it was skipped)."""
        m = self.matrix.copy()
        if not self.before_first:
            m[0] = 0.0
        out = metrics_by_columns(m, self.stream, self.columns, self.reference)
        if self.reference is None and self.stream.hard_boundaries:
            out["forward_transfer_reference"] = f"missing: {self.reference_note}" if self.reference_note else "missing"
        out["success_matrix"] = [[float(v) for v in row] for row in self.matrix]
        out["episodes_per_task"] = self.episodes
        out.update(self.extra_metrics)
        return out

    def write_metrics(self, trainer: pl.Trainer) -> None:
        if trainer.is_global_zero and self.run_dir is not None:
            from configs import write_json_atomic

            write_json_atomic(self.run_dir / "metrics.json", self.metrics())

    def timing(self) -> dict[str, Any]:
        """``timing.json``: run seconds when each row was done, the seconds each row took, and the total."""
        done = [t for t in self.row_elapsed if t is not None]
        per_row, last = [], 0.0
        for t in self.row_elapsed:
            per_row.append(None if t is None else t - last)
            last = t if t is not None else last
        return {"seconds_at_row": self.row_elapsed, "seconds_per_row": per_row,
                "total_seconds": done[-1] if done else None, "processes": self._processes,
                "rows": ["before training" if r == 0 else f"after bucket {r}" for r in range(len(self.row_elapsed))]}

    def write_timing(self) -> None:
        if self.run_dir is not None:
            from configs import write_json_atomic

            write_json_atomic(self.run_dir / "timing.json", self.timing())

    def state_dict(self) -> dict[str, Any]:
        return {"matrix": self.matrix.tolist(), "elapsed": self.elapsed(), "row_elapsed": list(self.row_elapsed),
                "processes": self._processes}

    def load_state_dict(self, state_dict: Mapping[str, Any]) -> None:
        m = np.asarray(state_dict["matrix"], dtype=float)
        if m.shape != self.matrix.shape:
            raise ValueError(f"checkpoint success matrix has shape {m.shape}, this run needs {self.matrix.shape}")
        self.matrix = m
        # Checkpoints from before the timing was kept have no clock: it starts again from this process.
        self._elapsed_before = float(state_dict.get("elapsed", 0.0))
        self._processes = int(state_dict.get("processes", 0)) + 1
        rows = state_dict.get("row_elapsed")
        if rows is not None and len(rows) == len(self.row_elapsed):
            self.row_elapsed = list(rows)
