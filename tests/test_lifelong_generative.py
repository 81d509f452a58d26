"""Generators for generative replay (lifelong.generative), at smoke sizes on real pieces."""

from __future__ import annotations

import json
import math
import warnings

import lightning.pytorch as pl
import pytest
import torch
from lightning.pytorch.loggers import CSVLogger
from tensordict import TensorDict

from configs.errors import ConfigError
from lifelong.generative import (
    Generator,
    GeneratorConfig,
    cosine_alpha_bar,
    cosine_beta_schedule,
    make_windows,
    train_generator,
)

torch.set_num_threads(1)

# Four modes: (timestep 0 | 5) x (task 0 | 1), each a tight blob at its own corner.
MODES = {(0, 0): (-1.0, -1.0), (5, 0): (1.0, -1.0), (0, 1): (-1.0, 1.0), (5, 1): (1.0, 1.0)}


def toy_data(n: int = 2000, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    which = torch.randint(0, 4, (n,), generator=g)
    keys = list(MODES)
    t = torch.tensor([keys[i][0] for i in which])
    k = torch.tensor([keys[i][1] for i in which])
    centre = torch.tensor([MODES[keys[i]] for i in which])
    obs = centre + 0.08 * torch.randn(n, 2, generator=g)
    return TensorDict({"observation": obs, "timestep": t, "task_id": k}, batch_size=[n])


def smoke_cfg(**kw) -> GeneratorConfig:
    base = {"diffusion_steps": 50, "sampler": "ddim", "sample_steps": 10, "unet_dim": 16, "unet_mults": (1, 2, 2, 2),
                "batch_size": 128, "lr": 2e-3, "ema_start": 0, "ema_every": 1, "ema_decay": 0.9, "log_every": 10,
                "gan_hidden": (64,) * 6, "gan_critic_hidden": (64, 64), "gan_noise_dim": 8, "gan_time_dim": 16,
                "gan_lr": 1e-3,
                "n_critic": 5, "sample_batch": 512, "std_floor": 0.01}
    base.update(kw)
    return GeneratorConfig(**base)


def make_gen(**kw) -> Generator:
    return Generator(smoke_cfg(**kw), obs_dim=2, num_tasks=2, max_timestep=10, meta={"benchmark": "toy"})


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Generator, float]:
    torch.manual_seed(0)  # initial weights independent of which tests ran before
    data = toy_data()
    g = make_gen()
    g.fit_normaliser(data["observation"])
    g.update_range(data["observation"])
    before = g.replay_quality(data, seed=0)
    train_generator(g, data, steps=400, ckpt_dir=tmp_path_factory.mktemp("diff"), seed=0, progress=False)
    return g, before


def test_cosine_schedule_matches_closed_form():
    T = 1000
    betas = cosine_beta_schedule(T)
    t = torch.arange(T + 1, dtype=torch.float64)
    ab = torch.cos(((t / T) + 0.008) / 1.008 * math.pi / 2) ** 2 / math.cos(0.008 / 1.008 * math.pi / 2) ** 2
    assert torch.allclose(cosine_alpha_bar(t, T), ab)
    expected = (1 - ab[1:] / ab[:-1]).clamp(max=0.999)
    assert torch.allclose(betas, expected, atol=1e-12)
    assert float(betas[-1]) == pytest.approx(0.999)  # the clip bites only at the end
    assert (betas[:-1] < 0.999).all() and (betas > 0).all()
    # The product of (1 - beta) reproduces alpha_bar wherever no clipping happened.
    assert torch.allclose(torch.cumprod(1 - betas, 0)[:-1], ab[1:-1], rtol=1e-9)


def test_config_rejects_unknown_keys_and_values():
    with pytest.raises(ConfigError, match="unknown generator option 'windw'.*accepted: backbone"):
        GeneratorConfig(windw=16)
    with pytest.raises(ConfigError, match="sampler='euler'.*ancestral, ddim"):
        GeneratorConfig(sampler="euler")
    with pytest.raises(ConfigError, match="backbone='vae'"):
        GeneratorConfig(backbone="vae")
    with pytest.raises(ConfigError, match="gan_hidden.*6 widths"):
        GeneratorConfig(gan_hidden=[64, 64])
    with pytest.raises(ConfigError, match="window=0"):
        GeneratorConfig(window=0)
    cfg = GeneratorConfig(lr="3e-4", unet_mults=[1, 2, 4, 8], window=16)
    assert cfg.lr == 3e-4 and cfg.unet_mults == (1, 2, 4, 8)
    assert GeneratorConfig(**cfg.to_dict()) == cfg
    paper = GeneratorConfig()
    assert (paper.diffusion_steps, paper.steps_per_task, paper.warmup_steps) == (1000, 10_000, 50_000)
    assert (paper.sampler, paper.window, paper.gp_weight, paper.n_critic) == ("ancestral", 1, 10.0, 5)


def test_make_windows_pads_tails_and_keeps_trajectories_apart():
    obs = torch.arange(7.0).unsqueeze(1).repeat(1, 3)
    demos = TensorDict({"observation": obs, "timestep": torch.tensor([0, 1, 2, 0, 1, 0, 1]),
                        "trajectory": torch.tensor([0, 0, 0, 1, 1, 0, 0]),
                        "task_id": torch.tensor([0, 0, 0, 0, 0, 1, 1])}, batch_size=[7])
    one = make_windows(demos, 1)
    assert one["observation"].shape == (7, 3) and one["task_id"].tolist() == [0, 0, 0, 0, 0, 1, 1]
    w = make_windows(demos, 3)
    assert w["observation"].shape == (7, 3, 3)
    first = w["observation"][..., 0].tolist()
    assert first == [[0, 1, 2], [1, 2, 2], [2, 2, 2], [3, 4, 4], [4, 4, 4], [5, 6, 6], [6, 6, 6]]
    assert w["timestep"].tolist() == [0, 1, 2, 0, 1, 0, 1]
    with pytest.raises(KeyError, match="trajectory"):
        make_windows(demos.exclude("trajectory"), 2)


def test_diffusion_fits_a_2d_distribution(trained):
    g, before = trained
    after = g.replay_quality(toy_data(seed=1), seed=0)
    # A measurable drop of the sample distance (not only of the loss).
    assert after["energy_distance"] < 0.25 * before["energy_distance"], (before, after)
    assert after["nn_distance_real_to_gen"] < 0.5 * before["nn_distance_real_to_gen"]
    assert after["diffusion_loss"] < before["diffusion_loss"]


def test_conditioning_on_timestep_and_task_hits_its_own_mode(trained):
    g, _ = trained
    for (t, k), centre in MODES.items():
        cond = TensorDict({"timestep": torch.full((200,), t), "task_id": torch.full((200,), k)}, batch_size=[200])
        s = g.sample(condition=cond, seed=3)["observation"]
        dist = (s - torch.tensor(centre)).norm(dim=1)
        assert float((dist < 0.5).float().mean()) > 0.9, ((t, k), s.mean(0))


def test_sampling_is_batched_and_deterministic(trained):
    g, _ = trained
    calls = []
    handle = g.ema.register_forward_hook(lambda m, i, o: calls.append(i[0].shape[0]))
    try:
        # 400 conditions over 2 timesteps and 2 tasks, one chunk: exactly sample_steps network calls.
        cond = toy_data(400).select("timestep", "task_id")
        a = g.sample(condition=cond, seed=7)
        assert len(calls) == g.cfg.sample_steps and set(calls) == {400}
        calls.clear()
        # More rows than sample_batch: one loop per chunk of 512.
        big = toy_data(1200).select("timestep", "task_id")
        out = g.sample(condition=big, seed=7)
        assert len(calls) == 3 * g.cfg.sample_steps and sorted(set(calls)) == [176, 512]
        assert out["observation"].shape == (1200, 2) and torch.equal(out["timestep"], big["timestep"])
    finally:
        handle.remove()
    b = g.sample(condition=cond, seed=7)
    c = g.sample(condition=cond, seed=8)
    assert torch.equal(a["observation"], b["observation"])
    assert not torch.equal(a["observation"], c["observation"])
    with pytest.raises(ValueError, match=r"timestep values must lie in \[0, 10\)"):
        g.sample(condition=TensorDict({"timestep": torch.tensor([10]), "task_id": torch.tensor([0])}, [1]))
    with pytest.raises(KeyError, match="task"):
        g.sample(condition=TensorDict({"timestep": torch.tensor([1])}, [1]))


def test_gan_fits_a_2d_distribution(tmp_path):
    torch.manual_seed(0)  # initial weights independent of which tests ran before
    data = toy_data()
    g = make_gen(backbone="gan")
    g.fit_normaliser(data["observation"])
    before = g.replay_quality(data, seed=0)
    train_generator(g, data, steps=300, ckpt_dir=tmp_path, seed=0, progress=False)
    after = g.replay_quality(toy_data(seed=1), seed=0)
    assert "diffusion_loss" not in after
    # Measured over init seeds 0..4 at 300 steps: the energy distance fell to 0.24..0.48 of the untrained GAN's (the
    # order of earlier tests once changed the unseeded init enough to land at 0.53 against a 0.5 bound).
    assert after["energy_distance"] < 0.6 * before["energy_distance"], (before, after)


def _interrupting(monkeypatch, at: int, batches: str = "StepBatches"):
    from lifelong.generative import train as train_mod

    cls = getattr(train_mod, batches)
    orig = cls.__iter__

    def it(self):
        for i, b in enumerate(orig(self)):
            if self.start + i == at:
                raise RuntimeError("simulated kill")
            yield b

    monkeypatch.setattr(cls, "__iter__", it)


@pytest.mark.parametrize("backbone", ["diffusion", "gan"])
def test_resume_gives_identical_weights(tmp_path, monkeypatch, backbone):
    data = toy_data(500)
    steps = 30
    ref = make_gen(backbone=backbone)
    torch.manual_seed(0)
    killed = make_gen(backbone=backbone)
    killed.load_state_dict(ref.state_dict())
    train_generator(ref, data, steps=steps, ckpt_dir=tmp_path / "ref", seed=5, progress=False, ckpt_every=10)
    with monkeypatch.context() as m:
        _interrupting(m, at=25)
        with pytest.raises(RuntimeError, match="simulated kill"):
            train_generator(killed, data, steps=steps, ckpt_dir=tmp_path / "run", seed=5, progress=False,
                            ckpt_every=10)
    fresh = make_gen(backbone=backbone)  # a new process: fresh object, state only from the checkpoint
    torch.manual_seed(123)  # and a different global RNG state
    train_generator(fresh, data, steps=steps, ckpt_dir=tmp_path / "run", seed=5, progress=False, ckpt_every=10)
    sa, sb = ref.state_dict(), fresh.state_dict()
    assert int(sb["steps_trained"]) == steps
    for key in sa:
        assert torch.equal(sa[key], sb[key]), key
    # A finished checkpoint is just loaded; another call's checkpoint is refused.
    again = make_gen(backbone=backbone)
    train_generator(again, data, steps=steps, ckpt_dir=tmp_path / "run", seed=5, progress=False)
    assert all(torch.equal(v, again.state_dict()[k]) for k, v in sa.items())
    with pytest.raises(ValueError, match="steps=30, seed=5"):
        train_generator(make_gen(backbone=backbone), data, steps=40, ckpt_dir=tmp_path / "run", seed=5,
                        progress=False)


def test_dynamics_model_resumes_through_the_same_loop_to_identical_weights(tmp_path, monkeypatch):
    from lifelong.generative.dynamics import DynamicsModel, train_dynamics

    g = torch.Generator().manual_seed(1)
    data = TensorDict({"observation": torch.randn(400, 3, generator=g), "action": torch.randn(400, 2, generator=g),
                       "next_observation": torch.randn(400, 3, generator=g)}, batch_size=[400])

    def model():
        torch.manual_seed(0)
        return DynamicsModel(3, 2, 16)

    kw = dict(steps=30, batch_size=64, lr=1e-3, seed=7, ckpt_every=10)
    ref = train_dynamics(model(), data, ckpt_dir=tmp_path / "ref", **kw)
    with monkeypatch.context() as m:
        _interrupting(m, at=25, batches="RowBatches")
        with pytest.raises(RuntimeError, match="simulated kill"):
            train_dynamics(model(), data, ckpt_dir=tmp_path / "run", **kw)
    torch.manual_seed(123)
    fresh = train_dynamics(model(), data, ckpt_dir=tmp_path / "run", **kw)
    assert int(fresh.steps_trained) == 30
    assert all(torch.equal(v, fresh.state_dict()[k]) for k, v in ref.state_dict().items())
    assert not torch.equal(ref.net[0].weight, model().net[0].weight)  # it did train
    with pytest.raises(ValueError, match="steps=30, seed=7"):
        train_dynamics(model(), data, ckpt_dir=tmp_path / "run", **{**kw, "seed": 8})


class _Outer(pl.LightningModule):
    """A tiny outer model whose training reads the global RNG (dropout, random inputs)."""

    def __init__(self):
        super().__init__()
        self.net = torch.nn.Sequential(torch.nn.Linear(4, 16), torch.nn.Dropout(0.5), torch.nn.Linear(16, 1))

    def training_step(self, batch, batch_idx):
        x = torch.randn(8, 4)
        loss = self.net(x).pow(2).mean()
        self.log("outer_loss", loss, on_step=True)
        return loss

    def train_dataloader(self):
        return torch.utils.data.DataLoader(list(range(8)), batch_size=1)

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.1)


class _TrainsGenerator(pl.Callback):
    def __init__(self, ckpt_dir):
        self.ckpt_dir, self.generator, self.trained = ckpt_dir, make_gen(), False

    def on_train_epoch_end(self, trainer, pl_module):
        if trainer.current_epoch == 0:
            train_generator(self.generator, toy_data(300), steps=20, ckpt_dir=self.ckpt_dir, seed=0,
                            progress=False, logger=trainer.loggers[0], log_prefix="gen")
            self.trained = True


def _outer_run(root, with_generator: bool):
    cb = _TrainsGenerator(root / "gen")  # built before seeding: its initialisation is not what is tested
    torch.manual_seed(0)
    model = _Outer()
    logger = CSVLogger(root, name="outer")
    trainer = pl.Trainer(max_epochs=2, logger=logger, callbacks=[cb] if with_generator else [],
                         enable_progress_bar=False, enable_model_summary=False, log_every_n_steps=1,
                         default_root_dir=root, accelerator="cpu")
    trainer.fit(model)
    return trainer, model, cb, logger


def test_nested_train_generator_does_not_disturb_the_outer_trainer(tmp_path):
    t_plain, m_plain, _, _ = _outer_run(tmp_path / "plain", with_generator=False)
    t_nest, m_nest, cb, logger = _outer_run(tmp_path / "nested", with_generator=True)
    assert cb.trained and int(cb.generator.steps_trained) == 20
    assert t_nest.global_step == t_plain.global_step == 16 and t_nest.current_epoch == 2
    for a, b in zip(m_plain.parameters(), m_nest.parameters()):
        assert torch.equal(a, b)  # the outer RNG stream and optimisation are untouched
    assert t_nest.lightning_module is m_nest and t_nest.logger is logger
    metrics = (tmp_path / "nested" / "outer" / "version_0" / "metrics.csv").read_text()
    assert "outer_loss" in metrics and "gen/loss" in metrics


def test_checkpoint_from_another_benchmark_or_obs_size_is_refused(tmp_path, trained):
    g, _ = trained
    path = g.save(tmp_path / "gen.ckpt")
    back = Generator.load(path, expected_meta={"benchmark": "toy", "obs_dim": 2})
    x = toy_data(64).select("timestep", "task_id")
    assert torch.equal(back.sample(condition=x, seed=1)["observation"], g.sample(condition=x, seed=1)["observation"])
    with pytest.raises(ValueError, match="benchmark='toy', this run has benchmark='cw10'"):
        Generator.load(path, expected_meta={"benchmark": "cw10"})
    with pytest.raises(ValueError, match="obs_dim=2, this run has obs_dim=39"):
        Generator.load(path, expected_meta={"obs_dim": 39})
    with pytest.raises(ValueError, match="no 'tasks'"):
        Generator.load(path, expected_meta={"tasks": ["hammer"]})


def test_windowed_unet_and_l1_loss_train(tmp_path):
    # The reference code's setting: windows of consecutive frames, L1 loss.
    n = 200
    demos = TensorDict({"observation": torch.randn(n, 3), "timestep": torch.arange(n) % 20,
                        "trajectory": torch.arange(n) // 20, "task_id": torch.zeros(n, dtype=torch.long)}, [n])
    data = make_windows(demos, 6)
    g = Generator(smoke_cfg(window=6, loss="l1"), obs_dim=3, num_tasks=1, max_timestep=20)
    train_generator(g, data, steps=5, ckpt_dir=tmp_path, seed=0, progress=False)
    out = g.sample(condition=data[:7].select("timestep"), seed=0)
    assert out["observation"].shape == (7, 6, 3) and torch.isfinite(out["observation"]).all()
    q = g.replay_quality(data, seed=0)
    assert q["diffusion_loss"] == q["diffusion_loss_l1"]


def test_dgr_generator_needs_no_timestep(tmp_path):
    data = toy_data(300).exclude("timestep")
    g = make_gen(timestep_conditioned=False)
    train_generator(g, data, steps=5, ckpt_dir=tmp_path, seed=0, progress=False)
    out = g.sample(condition=TensorDict({"task_id": torch.tensor([0, 1, 1])}, [3]), seed=0)
    assert out["observation"].shape == (3, 2) and "timestep" not in out
    assert g.denoiser.time_mlp is None  # DGR: no timestep path at all


def test_dynamics_model_learns_and_rolls_out():
    from lifelong.generative import DynamicsModel, transitions

    g = torch.Generator().manual_seed(0)
    # 50 trajectories of 20 steps of s' = s + 0.1 a, a = -s (a contraction toward 0).
    s = torch.randn(50, 2, generator=g)
    rows = []
    for j in range(20):
        a = -s + 0.05 * torch.randn(50, 2, generator=g)
        rows.append((s.clone(), a, j))
        s = s + 0.1 * a
    demos = TensorDict({"observation": torch.stack([r[0] for r in rows], 1).reshape(-1, 2),
                        "action": torch.stack([r[1] for r in rows], 1).reshape(-1, 2),
                        "timestep": torch.arange(20).repeat(50), "trajectory": torch.arange(50).repeat_interleave(20)},
                       batch_size=[1000])
    tr = transitions(demos)
    assert tr.shape[0] == 50 * 19
    assert torch.allclose(tr["next_observation"], tr["observation"] + 0.1 * tr["action"], atol=1e-6)
    model = DynamicsModel(2, 2, 64)
    model.fit_normaliser(tr)
    untrained = float(model.loss(tr))
    losses = model.fit(tr, steps=300, batch_size=128, lr=3e-3, seed=0)
    assert losses[-1] < 0.05 * untrained
    out = model.rollout(torch.ones(3, 2), lambda x: -x, steps=10)
    truth = torch.ones(3, 2) * 0.9 ** 9
    assert out["observation"].shape == (3, 10, 2) and torch.allclose(out["observation"][:, -1], truth, atol=0.05)


def test_toy_metrics_separate_order_from_coverage():
    from lifelong.toy import coverage, demonstrations, per_timestep_distance, true_path

    path = true_path()
    exact = path.unsqueeze(0).repeat(3, 1, 1)
    shuffled = path[torch.randperm(path.shape[0], generator=torch.Generator().manual_seed(0))].unsqueeze(0)
    assert float(per_timestep_distance(exact, path).max()) == 0.0 and coverage(exact, path) == 1.0
    # DGR-like: every point present but out of order -> full coverage, large per-timestep distance.
    assert coverage(shuffled, path) == 1.0 and float(per_timestep_distance(shuffled, path).mean()) > 0.5
    # CRIL-like drift after the first turn -> low coverage.
    drifted = exact[:1].clone()
    drifted[0, 20:] += torch.tensor([0.0, 0.5])
    assert coverage(drifted, path) < 0.7
    demos = demonstrations(4, path, seed=0)
    assert demos.shape[0] == 4 * path.shape[0] and int(demos["timestep"].max()) == path.shape[0] - 1


def test_a_later_task_outside_the_first_tasks_spread_is_still_generated(tmp_path):
    # Task 0 never moves in its second dimension; task 1 spreads over it. A normaliser frozen on task 0 puts task
    # 1 at about 100 of task 0's (floored) standard deviations, where samples from N(0, I) never arrive; the
    # normaliser refitted at the second call (task 0 and task 1 together, as a bucket's real plus replay) keeps
    # both in range.
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)

    def task(k: int, n: int = 1500) -> TensorDict:
        obs = torch.stack([torch.randn(n, generator=g) * 0.2 + (2 * k - 1),
                           k * (1 + 0.3 * torch.randn(n, generator=g))], 1)
        return TensorDict({"observation": obs, "timestep": torch.zeros(n, dtype=torch.long),
                           "task_id": torch.full((n,), k)}, batch_size=[n])

    gen = make_gen()
    train_generator(gen, task(0), steps=150, ckpt_dir=tmp_path / "first", seed=0, progress=False)
    both = torch.cat([task(0), task(1)])
    train_generator(gen, both, steps=400, ckpt_dir=tmp_path / "second", seed=1, progress=False)
    held_out = task(1, 500)
    spread = float(held_out["observation"][:, 1].std())
    assert gen.obs_std[1] > 0.5 * spread / 2  # refitted on both tasks (task 0's own std there is 0, floored at 0.01)
    from lifelong.generative.quality import energy_distance

    apart = energy_distance(task(0, 500)["observation"], held_out["observation"])
    q = gen.replay_quality(held_out, seed=0)
    assert q["energy_distance"] < 0.1 * apart, (q, apart)


def test_task_normaliser_keeps_one_scale_per_task_and_samples_with_it():
    # normalise="task": each task's rows get their own mean/std (a task absent from the data gets the statistics of
    # all rows), and a sample for task k is denormalised with task k's statistics.
    g = torch.Generator().manual_seed(0)
    obs = torch.cat([torch.randn(300, 2, generator=g) * 0.1, torch.randn(200, 2, generator=g) * 3 + 10])
    task = torch.cat([torch.zeros(300), torch.ones(200)]).long()
    gen = Generator(smoke_cfg(normalise="task", clip_denoised=False), obs_dim=2, num_tasks=3, max_timestep=10)
    assert tuple(gen.obs_mean.shape) == (3, 2)
    gen.fit_normaliser(obs, task)
    for k, rows in ((0, obs[:300]), (1, obs[300:]), (2, obs)):
        assert torch.allclose(gen.obs_mean[k], rows.mean(0), atol=1e-5)
        assert torch.allclose(gen.obs_std[k], rows.std(0, unbiased=False).clamp_min(0.01), atol=1e-5)
    z = gen.normalise(obs, task)
    assert z[:300].std(0).sub(1).abs().max() < 0.01 and z[300:].std(0).sub(1).abs().max() < 0.01
    assert torch.allclose(gen.denormalise(z, task), obs, atol=1e-4)
    cond = TensorDict({"timestep": torch.zeros(8, dtype=torch.long), "task_id": torch.tensor([0, 1] * 4)},
                      batch_size=[8])
    before = gen.sample(condition=cond, seed=3)["observation"]
    gen.obs_mean[1] += 100.0  # moves task 1's samples, and only them, by exactly that
    after = gen.sample(condition=cond, seed=3)["observation"]
    assert torch.allclose(after[0::2], before[0::2])
    assert torch.allclose(after[1::2] - before[1::2], torch.full((4, 2), 100.0))
    with pytest.raises(ValueError, match="task ids"):
        gen.fit_normaliser(obs, force=True)
    with pytest.raises(ConfigError, match="task_conditioned"):
        smoke_cfg(normalise="task", task_conditioned=False)


def test_a_denoiser_narrower_than_the_state_warns():
    # Its first level would be a rank bottleneck between x_t and the noise estimate (the small preset's first
    # width, 32 channels for Meta-World's 39 dimensions, left the replay over-dispersed).
    with pytest.warns(UserWarning, match="rank-8 bottleneck.*unet_dim >= 12"):
        Generator(smoke_cfg(unet_dim=8, unet_groups=4), obs_dim=12, num_tasks=2, max_timestep=10)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Generator(smoke_cfg(unet_dim=16), obs_dim=12, num_tasks=2, max_timestep=10)


def test_samples_keep_the_spread_of_many_dimensional_states_within_a_timestep(tmp_path):
    # States of 12 dimensions on a curve through the timesteps, each with a small spread around it: the replay
    # must keep that spread, not leave noise in some dimensions (what a too-narrow denoiser does).
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    n, d = 3000, 12
    t = torch.randint(0, 10, (n,), generator=g)
    phase = torch.arange(d) * 0.7
    def centre(j):
        return torch.sin(j[:, None].float() * 0.6 + phase)
    obs = centre(t) + 0.05 * torch.randn(n, d, generator=g)
    data = TensorDict({"observation": obs, "timestep": t, "task_id": torch.zeros(n, dtype=torch.long)}, batch_size=[n])
    gen = Generator(smoke_cfg(unet_dim=16, diffusion_steps=1000), obs_dim=d, num_tasks=2, max_timestep=10)
    train_generator(gen, data, steps=1000, ckpt_dir=tmp_path, seed=0, progress=False)
    cond = data[:1000].select("timestep", "task_id")
    s = gen.sample(condition=cond, seed=1)["observation"]
    spread = (s - centre(cond["timestep"])).pow(2).mean().sqrt()
    # The data's own spread is 0.05. This short training reaches about 0.46 (10 DDIM steps; 0.14 after 2,000 steps
    # at width 32), where a denoiser of width 8, a rank-8 bottleneck for 12 dimensions, stays at 1.34.
    assert spread < 0.7, spread


def test_toy_command_is_reproducible_and_orders_the_methods(tmp_path):
    from lifelong import toy

    runs = [tmp_path / "a", tmp_path / "b"]
    for out in runs:
        assert toy.main(["--preset", "smoke", "--out", str(out), "--seed", "3", "--trajectories", "8"]) == 0
    a, b = (json.loads((r / "toy.json").read_text()) for r in runs)
    for res in (a, b):
        for m in res["methods"].values():
            m.pop("train_seconds")
    assert a == b  # the same seed in another folder: the same networks, samples and figures
    m = a["methods"]
    assert set(m) == {"CRIL", "DGR", "t-DGR"}
    assert all(len(v["per_timestep_distance"]) == a["path_length"] for v in m.values())
    assert m["t-DGR"]["mean_distance"] < m["DGR"]["mean_distance"]  # the timestep keeps t-DGR's points in order
    assert (runs[0] / "toy.png").stat().st_size > 0


def test_exp_mish_is_torchs_mish_in_value_and_gradient():
    from lifelong.generative.unet import Mish

    x = torch.cat([torch.linspace(-60, 60, 20_001), torch.tensor([0.0, -1e-30, 1e-30, 88.0, -104.0])])
    x.requires_grad_(True)
    ours, ref = Mish("exp")(x), torch.nn.functional.mish(x)
    assert torch.isfinite(ours).all()
    assert (ours - ref).abs().max() <= 2e-6
    g_ours, = torch.autograd.grad(ours.sum(), x)
    g_ref, = torch.autograd.grad(ref.sum(), x)
    assert (g_ours - g_ref).abs().max() <= 4e-6
    assert torch.autograd.gradcheck(Mish("exp"), (torch.randn(64, dtype=torch.float64, requires_grad=True) * 6,))
    half = (torch.randn(256) * 20).to(torch.bfloat16)
    assert Mish("exp")(half).dtype == torch.bfloat16
    assert (Mish("exp")(half).float() - torch.nn.functional.mish(half.float())).abs().max() <= 0.13  # bf16 ulp at 20
    with pytest.raises(ValueError, match="accepted: auto, exp, torch"):
        Mish("fast")


def test_unet_mish_choice_changes_only_rounding():
    from lifelong.generative.unet import TemporalUnet

    nets = {}
    for impl in ("torch", "exp"):
        torch.manual_seed(0)
        nets[impl] = TemporalUnet(obs_dim=39, window=1, num_tasks=3, dim=64, mults=(1, 2, 2, 2), mish=impl)
    g = torch.Generator().manual_seed(1)
    x = torch.randn(32, 1, 39, generator=g)
    steps, j, k = torch.randint(0, 1000, (32,), generator=g), torch.randint(0, 200, (32,)), torch.randint(0, 3, (32,))
    outs = {impl: net(x, steps, j, k) for impl, net in nets.items()}
    assert (outs["torch"] - outs["exp"]).abs().max() <= 1e-5
    with pytest.raises(ConfigError, match="unet_mish"):
        GeneratorConfig(unet_mish="fast")


def test_compile_falls_back_to_eager_training_with_a_warning(tmp_path, monkeypatch):
    def broken(module, **kwargs):
        def call(*args):
            raise RuntimeError("no C compiler found")
        return call

    monkeypatch.setattr(torch, "compile", broken)
    torch.manual_seed(0)
    data = toy_data(256)
    g = make_gen(compile=True)
    with pytest.warns(RuntimeWarning, match="no C compiler found"):
        train_generator(g, data, steps=3, ckpt_dir=tmp_path / "a", seed=0, progress=False)
    torch.manual_seed(0)
    eager = make_gen()
    train_generator(eager, data, steps=3, ckpt_dir=tmp_path / "b", seed=0, progress=False)
    for (name, a), b in zip(g.state_dict().items(), eager.state_dict().values()):
        assert torch.equal(a, b), name  # the fallback is the eager computation
    assert not any("compiled" in k for k in g.state_dict())
    with pytest.raises(ConfigError, match="compile"):
        GeneratorConfig(compile="yes")


@pytest.mark.slow
def test_compiled_training_matches_eager_training(tmp_path):
    torch.manual_seed(0)
    data = toy_data(512)
    runs = {}
    for compiled in (False, True):
        torch.manual_seed(0)
        g = make_gen(compile=compiled)
        train_generator(g, data, steps=20, ckpt_dir=tmp_path / str(compiled), seed=0, progress=False)
        runs[compiled] = g.state_dict()
    for name, a in runs[False].items():
        assert torch.allclose(a.float(), runs[True][name].float(), atol=1e-4, rtol=1e-3), name


def test_generator_trains_in_the_runs_precision(tmp_path):
    dtypes: list[torch.dtype] = []
    for precision in ("32-true", "bf16-mixed"):
        torch.manual_seed(0)
        g = make_gen()
        hook = g.denoiser.register_forward_hook(lambda m, i, out: dtypes.append(out.dtype))
        train_generator(g, toy_data(200), steps=3, ckpt_dir=tmp_path / precision, seed=0, progress=False,
                        precision=precision)
        hook.remove()
        assert all(p.dtype == torch.float32 for p in g.parameters())  # mixed: the weights stay float32
    assert dtypes == [torch.float32] * 3 + [torch.bfloat16] * 3


def test_replay_sampling_and_labelling_run_in_the_runs_precision():
    import lightning.pytorch as pl

    from callbacks.replay.trainer import precision_context, run_precision

    for precision, autocast in (("32-true", False), ("bf16-mixed", True)):
        trainer = pl.Trainer(accelerator="cpu", precision=precision, logger=False, enable_checkpointing=False,
                             enable_progress_bar=False, enable_model_summary=False)
        assert run_precision(trainer) == precision
        with precision_context(trainer):
            assert torch.is_autocast_enabled("cpu") is autocast
            out = torch.nn.Linear(4, 4)(torch.randn(2, 4))
        assert out.dtype == (torch.bfloat16 if autocast else torch.float32)
