# run config, sealed: the last line holds the SHA-256 of the lines above it
seed: 2
benchmark: cw10
tasks: null
strategies:
- cril
preset: small
data:
  demos_per_task: 100
  max_steps: 200
  seed: 0
  workers: null
  cache_dir: null
train:
  epochs_per_bucket: 30
  batch_size: 256
  lr: 0.001
  betas:
  - 0.9
  - 0.999
  eps: 1.0e-08
  weight_decay: 0.0
  hidden: 512
  layers: 4
  observation_norm: none
  clip_actions: true
  log_every_n_steps: 50
  reset_optimizer: false
eval:
  episodes: 30
  max_steps: 200
  workers: null
  before_first: true
  reference_dir: null
trainer:
  accelerator: cpu
  devices: 1
  num_nodes: 1
  precision: bf16-mixed
  strategy: auto
  progress_bar: null
  threads: 1
  loggers: null
strategy_options:
  cril:
    replay_ratio: 0.9
    generator: diffusion
    replay_length: global
    max_timestep: 200
    quality_demos: 10
    generator_config:
      backbone: diffusion
      window: 1
      timestep_conditioned: false
      task_conditioned: true
      loss: l2
      diffusion_steps: 1000
      sampler: ddim
      sample_steps: 10
      clip_denoised: true
      steps_per_task: 5000
      warmup_steps: 5000
      batch_size: 256
      lr: 0.001
      betas:
      - 0.9
      - 0.999
      eps: 1.0e-08
      ema_decay: 0.995
      ema_every: 10
      ema_start: 2000
      sample_batch: 4096
      normalise: task
      std_floor: 0.1
      unet_dim: 64
      unet_mults:
      - 1
      - 2
      - 2
      - 2
      unet_kernel: 5
      unet_groups: 8
      unet_mish: auto
      compile: true
      gan_noise_dim: 64
      gan_hidden:
      - 128
      - 256
      - 256
      - 256
      - 256
      - 128
      gan_critic_hidden:
      - 256
      - 128
      gan_time_dim: 64
      gan_lr: 0.0001
      gan_betas:
      - 0.0
      - 0.9
      gp_weight: 10.0
      n_critic: 5
      log_every: 50
      quality_samples: 1024
    dynamics:
      hidden: 256
      layers: 3
      steps_per_task: 5000
      warmup_steps: 5000
      batch_size: 256
      lr: 0.001
strategy_overrides:
  cril:
    strategy_options:
      cril:
        generator_config:
          unet_dim: 64
          unet_mults:
          - 1
          - 2
          - 2
          - 2
          batch_size: 256
          lr: 0.001
          steps_per_task: 5000
          warmup_steps: 5000
          sampler: ddim
          sample_steps: 10
          quality_samples: 1024
          gan_hidden:
          - 128
          - 256
          - 256
          - 256
          - 256
          - 128
          gan_critic_hidden:
          - 256
          - 128
          compile: true
        dynamics:
          hidden: 256
          steps_per_task: 5000
          warmup_steps: 5000
          batch_size: 256
          lr: 0.001
# sha256 of the lines above: a14ee0f0df0a1ee0285be58d9ccdede0a7e053368eeebd5f5bf1f3ffe921a646
