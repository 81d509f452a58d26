# run config, sealed: the last line holds the SHA-256 of the lines above it
seed: 3
benchmark: cw10
tasks: null
strategies:
- tdgr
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
  tdgr:
    replay_ratio: 0.9
    generator: diffusion
    replay_length: global
    max_timestep: 200
    quality_demos: 10
    priority: drift
    priority_temperature: 1.0
    generator_config:
      window: 1
      loss: l2
      normalise: task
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
strategy_overrides:
  multitask:
    train:
      epochs_per_bucket: 60
  packnet:
    strategy_options:
      packnet:
        retrain_epochs: 15
  ewc:
    strategy_options:
      ewc:
        max_samples: 2048
  tdgr:
    strategy_options:
      tdgr:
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
  dgr:
    strategy_options:
      dgr:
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
# sha256 of the lines above: 16bbcab7061f751e892e55126442c1136d4f64f8fadc1acfc5b4be10e53516e4
