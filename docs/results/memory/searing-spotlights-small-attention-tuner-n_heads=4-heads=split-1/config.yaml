# run config, sealed: the last line holds the SHA-256 of the lines above it
task: searing-spotlights
method: attention-tuner
preset: small
seed: 1
data:
  n: 10000
  seed: 0
  env_kwargs:
    light_dim_off_duration: 6
    agent_visible: false
    num_coins:
    - 1
    use_exit: true
    frame_size: 84
  val_fraction: 0.05
  annotated_fraction: 1.0
  annotation_noise: 0.0
  noise_q: false
  workers: null
  cache_dir: null
model:
  d_model: 128
  n_layers: 2
  n_heads: 4
  d_ff: 512
  dropout: 0.0
  max_steps: null
tuner:
  lam: 10.0
  layers:
  - 0
  heads: split
  head: 0
  self_pairs: false
  normalise: square
  rows: all
  split_mode: interleave
  recall: null
train:
  epochs: 20
  epochs_by_method:
    attention-tuner: 120
    vanilla: 120
  batch_size: 64
  lr: 0.001
  betas:
  - 0.9
  - 0.999
  eps: 1.0e-08
  weight_decay: 0.0
  lr_schedule: constant
  select: last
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
# sha256 of the lines above: 75ec187bb8f729c4483aa8582ca20f99162b2d89bcfe13f46143baa859a3bd1b
