# Sized for 2 CPU cores: CW10 Finetune in well under 2 hours.
# Calibration: docs/results/notes.md#preset-calibration-notes
train:
  epochs_per_bucket: 30
  batch_size: 256
  lr: 1.0e-3
data:
  demos_per_task: 100
eval:
  episodes: 30
trainer:
  # auto: bf16-mixed where bfloat16 is native (AVX512-BF16, AMX, CUDA), else 32-true; 1.51x a four-task t-DGR
  # run in CPU seconds where native (the learner 2.69x, the generator 1.21x): docs/results/speed.md
  precision: auto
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
  # tdgr/dgr/cril: the thesis' 4-level U-net at widths 64-128-128-128, 5,000 steps per bucket at batch 256, lr 1e-3.
  # Calibration: docs/results/notes.md#preset-calibration-notes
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
          compile: true  # 1.37x a training step on the CPU after ~80 s of compiling (lifelong/generative/config.py)
  dgr:
    strategy_options:
      dgr:
        generator_config: *small_generator
  cril:
    strategy_options:
      cril:
        generator_config: *small_generator
        dynamics: {hidden: 256, steps_per_task: 5000, warmup_steps: 5000, batch_size: 256, lr: 1.0e-3}
