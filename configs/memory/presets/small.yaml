# Under an hour per run on 2 CPU cores (this machine), keeping the thesis' effect on Hallway. Changed from the thesis
# (and nothing about the method): shorter tasks, a smaller model (d_model 128, 2 layers, ff 512), lr 1e-3 (1e-4 does
# not leave the chance plateau in this budget), fewer epochs (the same budget for both methods), 1,000 eval trials.
# Calibration and measured numbers: see the README (memory, small preset).
model:
  d_model: 128
  n_layers: 2
  n_heads: 2
  d_ff: 512
train:
  lr: 1.0e-3
  batch_size: 64
eval:
  trials: 1000
  every_n_epochs: 5
  trials_during_training: 200
per_task:
  hallway:
    data: {n: 6000, env_kwargs: {length: 5}}
    train: {epochs: 80}
  ordering:
    data: {n: 3000, env_kwargs: {length: 10}}
    train: {epochs: 40}
  counting:
    data: {n: 4000, env_kwargs: {length: 5, test_room_prob: 0.3, empty_tile_prob: 0.1}}
    train: {epochs: 40}
