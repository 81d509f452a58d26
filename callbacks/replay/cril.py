"""CRIL (Gao et al. 2021) on the generative-replay loop of :mod:`callbacks.replay.tdgr`.

A start-state generator (conditioned on the task only, trained on first states) plus a dynamics model
``(s, a) -> s'`` trained on real and replayed transitions (:mod:`callbacks.replay.dynamics`); a replayed trajectory is
rolled out autoregressively from a generated start state with the previous learner for ``L`` steps.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, ClassVar

import torch
from tensordict import TensorDict

from callbacks.replay.artifacts import save_atomic
from callbacks.replay.dynamics import clipped_transitions
from callbacks.replay.tdgr import ReplayStrategy
from callbacks.replay.trainer import RunLoggers, run_precision
from configs import ConfigError
from configs.integrity import read_torch
from configs.keys import LENGTH, OBS, TASK, TIMESTEP, TRAJECTORY

if TYPE_CHECKING:
    from lifelong.learner import Learner


class CRILStrategy(ReplayStrategy):
    """CRIL (Gao et al. 2021): a start-state generator plus a dynamics model; replay rolled out with the learner.

    Args:
        dynamics: sizes of the dynamics model ``(s, a) -> s'``: ``hidden``, ``layers`` (if the model takes it),
            ``steps_per_task``, ``warmup_steps``, ``batch_size``, ``lr``.
        **kwargs: as :class:`ReplayStrategy` (the generator is conditioned on the task only, window 1).
    """

    name = "cril"
    timestep_conditioned = False
    DYNAMICS_DEFAULTS: ClassVar[dict[str, Any]] = {"hidden": 512, "layers": 3, "steps_per_task": 10_000,
                                                    "warmup_steps": 50_000, "batch_size": 32, "lr": 1e-4}

    def __init__(self, *, dynamics: Mapping[str, Any] | None = None, **kwargs: Any) -> None:
        cfg = dict(kwargs.get("generator_config") or {})
        if cfg.get("window", 1) != 1:
            raise ConfigError(f"strategy_options.cril.generator_config.window = {cfg['window']!r}: CRIL's generator "
                              "makes start states only (window 1)")
        super().__init__(**kwargs)
        unknown = sorted(set(dynamics or {}) - set(self.DYNAMICS_DEFAULTS))
        if unknown:
            raise ConfigError(f"config key 'strategy_options.cril.dynamics.{unknown[0]}' is unknown "
                              f"(accepted: {', '.join(self.DYNAMICS_DEFAULTS)})")
        self.dynamics_cfg = {**self.DYNAMICS_DEFAULTS, **(dynamics or {})}
        self.dynamics_file: str | None = None
        self._dynamics = None

    def resolved_options(self, options: Mapping[str, Any]) -> dict[str, Any]:
        """As :class:`ReplayStrategy`'s, with the dynamics model's sizes written out too."""
        return {**super().resolved_options(options), "dynamics": dict(self.dynamics_cfg)}

    def to_generator_format(self, td: TensorDict) -> TensorDict:
        first = td[TIMESTEP] == 0
        return TensorDict({OBS: td[OBS][first].float(), TIMESTEP: torch.zeros(int(first.sum()), dtype=torch.long),
                           TASK: td[TASK][first].long()}, batch_size=[int(first.sum())])

    def units(self, plan: Sequence[tuple[int, int, int]]) -> TensorDict:
        """One unit per replayed trajectory: its task, length and trajectory id (rolled out from a start state)."""
        tasks = [torch.full((c,), t, dtype=torch.long) for t, c, _ in plan]
        lengths = [torch.full((c,), n, dtype=torch.long) for _, c, n in plan]
        total = sum(c for _, c, _ in plan)
        return TensorDict({TASK: torch.cat(tasks), TIMESTEP: torch.zeros(total, dtype=torch.long),
                           TRAJECTORY: torch.arange(total), LENGTH: torch.cat(lengths)}, batch_size=[total])

    def generate_chunk(self, trainer, learner, gen, units: TensorDict, *, seed: int) -> TensorDict:
        """Start states from the generator, then ``L`` steps rolled out with the learner and the dynamics model."""
        n = units.shape[0]
        cond = TensorDict({TIMESTEP: torch.zeros(n, dtype=torch.long, device=gen.device),
                           TASK: units[TASK].to(gen.device)}, batch_size=[n])
        start = gen.sample(n, cond, seed=seed)[OBS].float()
        if self._dynamics is None:
            self._dynamics = self.load_dynamics(trainer, start.shape[-1], learner).to(learner.device).eval()
        task = units[TASK].to(learner.device)
        steps = int(units[LENGTH].max())

        def policy(obs: torch.Tensor) -> torch.Tensor:
            return learner.act(obs, task).to(obs.device)

        traj = self._dynamics.rollout(start.to(learner.device), policy, steps, task=task)[OBS].cpu()
        ts = torch.arange(steps)[None, :].expand(n, steps)
        keep = ts < units[LENGTH][:, None]
        def rep(x):
            return x[:, None].expand(n, steps)[keep]
        return TensorDict({OBS: traj[keep], TASK: rep(units[TASK]), TIMESTEP: ts[keep],
                           TRAJECTORY: rep(units[TRAJECTORY])}, batch_size=[int(keep.sum())])

    def generate(self, trainer, learner, k, plan):
        self._dynamics = None  # the model of the last finished bucket, loaded once per generation
        try:
            return super().generate(trainer, learner, k, plan)
        finally:
            self._dynamics = None

    # -- the dynamics model ---------------------------------------------------------------------------------------
    def new_dynamics(self, trainer, learner: Learner, obs_dim: int):
        """A fresh dynamics model ``(s, a, task) -> s'`` (seeded from the run seed)."""
        from lifelong.generative.dynamics import DynamicsModel

        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self._seed(trainer, "dynamics-init"))
            return DynamicsModel(obs_dim, int(learner.hparams.action_dim), int(self.dynamics_cfg["hidden"]),
                                 layers=int(self.dynamics_cfg["layers"]), num_tasks=learner.num_tasks)

    def load_dynamics(self, trainer, obs_dim: int, learner: Learner):
        """The dynamics model of the last finished bucket (refused if it was trained for another run's data)."""
        model = self.new_dynamics(trainer, learner, obs_dim)
        state = read_torch(self._dir(trainer) / self.dynamics_file)
        if state.get("meta") != self.meta(trainer, obs_dim):
            raise ValueError(f"dynamics checkpoint {self.dynamics_file} was trained for {state.get('meta')}, this run "
                             f"needs {self.meta(trainer, obs_dim)}")
        model.load_state_dict(state["model"])
        return model

    def train_models(self, trainer, learner, k: int, real: TensorDict, replay: TensorDict | None) -> None:
        super().train_models(trainer, learner, k, real, replay)
        obs_dim = real[OBS].shape[-1]
        first = self.dynamics_file is None
        model = self.load_dynamics(trainer, obs_dim, learner) if not first else \
            self.new_dynamics(trainer, learner, obs_dim)
        parts = [clipped_transitions(real)]
        if replay is not None and replay.shape[0]:
            parts.append(clipped_transitions(replay))
        data = torch.cat(parts, 0)
        c = self.dynamics_cfg
        steps = int(c["steps_per_task"]) + (int(c["warmup_steps"]) if first else 0)
        from lifelong.generative.dynamics import train_dynamics

        train_dynamics(model, data, steps=steps, batch_size=int(c["batch_size"]), lr=float(c["lr"]),
                       ckpt_dir=self._bucket_dir(trainer, k) / "dynamics-train",
                       seed=self._seed(trainer, "dynamics", k),
                       accelerator="cuda" if learner.device.type == "cuda" else "cpu", ckpt_every=self.ckpt_every,
                       logger=RunLoggers.of(trainer), log_prefix=f"{self.name}/dynamics",
                       log_every=int(self.generator_cfg.log_every), precision=run_precision(trainer))
        out = self._dir(trainer) / f"dynamics-bucket-{k + 1:02d}.pt"
        save_atomic({"model": model.state_dict(), "meta": self.meta(trainer, obs_dim)}, out)

    def on_bucket_end(self, trainer, learner, bucket_index, bucket) -> None:
        super().on_bucket_end(trainer, learner, bucket_index, bucket)
        self.dynamics_file = f"dynamics-bucket-{bucket_index + 1:02d}.pt"

    def resume_files(self, state: Mapping[str, Any]) -> list[str]:
        return [*super().resume_files(state), *([state["dynamics_file"]] if state.get("dynamics_file") else [])]

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "dynamics_file": self.dynamics_file}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        super().load_state_dict(state)
        self.dynamics_file = state["dynamics_file"]
