betas: !!python/tuple
- 0.9
- 0.999
eps: 1.0e-08
lr: 0.001
lr_schedule: constant
model:
  d_ff: 512
  d_model: 128
  dropout: 0.0
  kind: nature
  max_steps: 119
  n_heads: 2
  n_layers: 2
  num_actions: 4
  obs_shape:
  - 42
  - 42
  - 3
tuner:
  head: 0
  heads: one
  lam: 10.0
  layers: !!python/tuple
  - 0
  normalise: square
  recall: null
  rows: all
  self_pairs: false
  split_mode: interleave
weight_decay: 0.0
