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
  # Memory Gym: Mortar Mayhem with 2 commands shown one frame each and 3 steps to reach each tile (9 steps an
  # episode); Mystery Path and Searing Spotlights at the thesis' settings.
  mortar-mayhem:
    data: {env_kwargs: {command_count: [2], command_show_duration: [1], command_show_delay: [0], explosion_delay: [3], explosion_duration: [1]}}
  mystery-path:
    data: {n: 48}
  searing-spotlights:
    data: {n: 48}
