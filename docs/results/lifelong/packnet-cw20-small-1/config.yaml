# run config, sealed: the last line holds the SHA-256 of the lines above it
seed: 1
benchmark: cw20
tasks: null
strategies:
- packnet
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
  packnet:
    prune: 0.75
    retrain_epochs: 15
strategy_overrides:
  packnet:
    strategy_options:
      packnet:
        retrain_epochs: 15
# sha256 of the lines above: 5e1adbcd92afa0fa0ac48ee22acf8c94065cd172b02bb1745eab5b7ab38e95ee
