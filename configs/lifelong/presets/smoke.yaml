# A minute-long run that exercises every code path: a few demonstrations, one epoch per bucket, 2 episodes.
train:
  epochs_per_bucket: 1
  batch_size: 64
  lr: 1.0e-3
  hidden: 64
  log_every_n_steps: 1
data:
  demos_per_task: 3
  max_steps: 200
eval:
  episodes: 2
  max_steps: 50
strategy_overrides:
  multitask:
    train:
      epochs_per_bucket: 2
  # packnet: one retraining epoch after the prune (every code path, a minute).
  packnet:
    strategy_options:
      packnet:
        retrain_epochs: 1
    # CW20 needs 20 slots: the 4-action output layer of a 64-wide net (256 weights) holds only 17 at prune 0.75.
    train:
      hidden: 128
  # tdgr/dgr/cril: a tiny generator (4-level U-net of width 40 at every level, just above the 39 state dimensions so
  # its first level is no bottleneck; 6-layer GAN of width 32) trained a few dozen steps,
  # DDIM with 4 denoising steps, 2 held-out demonstrations per task for the replay-quality curve.
  tdgr:
    strategy_options:
      tdgr:
        quality_demos: 2
        generator_config: &smoke_generator
          unet_dim: 40
          unet_mults: [1, 1, 1, 1]
          unet_groups: 4
          steps_per_task: 30
          warmup_steps: 30
          batch_size: 64
          lr: 1.0e-3
          ema_start: 0
          ema_every: 1
          sampler: ddim
          sample_steps: 4
          quality_samples: 256
          log_every: 10
          gan_noise_dim: 8
          gan_time_dim: 16
          gan_hidden: [32, 32, 32, 32, 32, 32]
          gan_critic_hidden: [32, 32]
  dgr:
    strategy_options:
      dgr:
        quality_demos: 2
        generator_config: *smoke_generator
  cril:
    strategy_options:
      cril:
        quality_demos: 2
        generator_config: *smoke_generator
        dynamics: {hidden: 32, steps_per_task: 30, warmup_steps: 30, batch_size: 64, lr: 1.0e-3}
