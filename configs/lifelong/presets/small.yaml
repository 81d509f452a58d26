# Sized for 2 CPU cores: CW10 Finetune in well under 2 hours. Calibration on this machine: with 30 epochs per
# task at batch 256 the learner needs lr 1e-3 (1e-4 underfits). Multitask passes over all tasks' data 60 times
# (the thesis' 2:1 ratio of multitask to per-task epochs).
train:
  epochs_per_bucket: 30
  batch_size: 256
  lr: 1.0e-3
data:
  demos_per_task: 100
eval:
  episodes: 30
strategy_overrides:
  multitask:
    train:
      epochs_per_bucket: 60
  # packnet: retrain half the bucket's epochs after the prune (the thesis' 125 of 250, here 15 of 30).
  packnet:
    strategy_options:
      packnet:
        retrain_epochs: 15
  # ewc: the Fisher of each bucket from 2,048 of its steps (per-sample gradients cost ~5 ms a step on a core).
  ewc:
    strategy_options:
      ewc:
        max_samples: 2048
  # tdgr/dgr/cril: the thesis' 4-level U-net at widths 64-128-128-128 (unet_dim 64, mults 1,2,2,2; the reference code
  # 128-256-512-1024) trained 5,000 steps per bucket at batch 256 and lr 1e-3 (plus 5,000 warm-up steps on the
  # first), sampled with 10 deterministic DDIM steps; the learner keeps the preset's 30 epochs at lr 1e-3.
  # Calibration on this machine: 3,000 generator steps were too few (a throwaway prototype); a first width of 32 is
  # narrower than the 39 state dimensions, a rank bottleneck that left the replay about 15 times as spread within a
  # timestep as the real states. Mults 1,2,4,8 at unet_dim 64 cost 134 ms a training step on one core against 48 ms
  # for 1,2,2,2, for the same bucket-1 replay quality on hammer (held-out diffusion loss 0.025 against 0.028, energy
  # distance 0.0062 against 0.0053): a CW10 t-DGR run about 4 h on one core, against about 2 h.
  tdgr:
    strategy_options:
      tdgr:
        generator_config: &small_generator
          unet_dim: 64
          unet_mults: [1, 2, 2, 2]
          batch_size: 256
          lr: 1.0e-3
          steps_per_task: 5000
          warmup_steps: 5000
          sampler: ddim
          sample_steps: 10
          quality_samples: 1024
          gan_hidden: [128, 256, 256, 256, 256, 128]
          gan_critic_hidden: [256, 128]
  dgr:
    strategy_options:
      dgr:
        generator_config: *small_generator
  cril:
    strategy_options:
      cril:
        generator_config: *small_generator
        dynamics: {hidden: 256, steps_per_task: 5000, warmup_steps: 5000, batch_size: 256, lr: 1.0e-3}
