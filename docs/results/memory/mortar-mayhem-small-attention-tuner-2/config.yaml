# run config, sealed: the last line holds the SHA-256 of the lines above it
task: mortar-mayhem
method: attention-tuner
preset: small
seed: 2
data:
  n: 1000
  seed: 0
  env_kwargs:
    command_count:
    - 8
    - 9
    - 10
    frame_size: 42
  val_fraction: 0.05
  annotated_fraction: 1.0
  annotation_noise: 0.0
  noise_q: false
  workers: null
  cache_dir: null
model:
  d_model: 128
  n_layers: 2
  n_heads: 2
  d_ff: 512
  dropout: 0.0
  max_steps: null
tuner:
  lam: 10.0
  layers:
  - 0
  heads: one
  head: 0
  self_pairs: false
  normalise: square
  rows: all
  split_mode: interleave
  recall: null
train:
  epochs: 200
  epochs_by_method:
    attention-tuner: 300
    vanilla: 600
  batch_size: 64
  lr: 0.001
  betas:
  - 0.9
  - 0.999
  eps: 1.0e-08
  weight_decay: 0.0
  lr_schedule: constant
  select: val-loss
  val_every_n_epochs: 1
  log_every_n_steps: 10
  gradient_clip_val: 1.0
eval:
  trials: 1000
  workers: null
  wave: 16
  every_n_epochs: 5
  trials_during_training: 200
  cache_tokens: null
  cache_policy: attention
  cache_window: null
  cache_heads: tuned
  cache_score: max
trainer:
  accelerator: cpu
  precision: bf16-mixed
  threads: 1
  progress_bar: null
  loggers: null
plots: true
# sha256 of the lines above: 29b0c33d2983364a87a19d87d915c88f2869b9fecf351449c1b1253c99e5dfd8
