# A minute or two on a laptop CPU: tiny model, tiny datasets, a few epochs. Checks that everything runs, not that it
# learns.
data:
  n: 96
  val_fraction: 0.1
model:
  d_model: 32
  n_layers: 2
  n_heads: 2
  d_ff: 64
train:
  epochs: 2
  batch_size: 16
  lr: 1.0e-3
  log_every_n_steps: 1
eval:
  trials: 16
  wave: 8
  workers: 2
per_task:
  hallway:
    data: {env_kwargs: {length: 3}}
  ordering:
    data: {env_kwargs: {length: 3}}
  counting:
    data: {env_kwargs: {length: 3, test_room_prob: 0.3, empty_tile_prob: 0.1}}
