# Under an hour per run on 2 CPU cores (Mystery Path and Searing Spotlights: up to 3), keeping the thesis' effect
# on Hallway.
# Calibration: docs/results/notes.md#preset-calibration-notes
model:
  d_model: 128
  n_layers: 2
  n_heads: 2
  d_ff: 512
  dropout: 0.0
train:
  lr: 1.0e-3
  batch_size: 64
  gradient_clip_val: 1.0  # not in the thesis: guards against a loss spike on leaving the plateau at lr 1e-3
trainer:
  # auto: bf16-mixed where bfloat16 is native (AVX512-BF16, AMX, CUDA), else 32-true. A training step where it is
  # native: 1.6x float32 on LTMB's Minigrid model, 1.67x on the 84x84 Nature CNN (docs/results/speed.md)
  precision: auto
eval:
  trials: 1000
  every_n_epochs: 5
  trials_during_training: 200
per_task:
  hallway:
    data: {n: 6000, env_kwargs: {length: 10}}
    train: {epochs: 40}       # 3,600 steps; length 10 (at length 5 the vanilla Transformer solves it too)
  ordering:
    data: {n: 3000, env_kwargs: {length: 10}}
    train: {epochs: 100}      # 4,500 steps (at 40 epochs AttentionTuner was still rising)
  counting:
    data: {n: 4000, env_kwargs: {length: 5, test_room_prob: 0.3, empty_tile_prob: 0.1}}
    train: {epochs: 40}       # 2,400 steps (the thesis' models do not solve Counting either)
  # Memory Gym: Mortar Mayhem at 42x42 with 8 to 10 commands; Mystery Path and Searing Spotlights at the thesis'
  # 84x84 (localisation tasks: docs/results/memory-fidelity.md), up to 3 hours of 2 cores each.
  # Calibration: docs/results/notes.md#preset-calibration-notes
  mortar-mayhem:
    data: {n: 1000, env_kwargs: {command_count: [8, 9, 10], frame_size: 42}}
    train: {epochs: 200, select: val-loss}  # val-loss: the final weights can sit in a loss spike
    eval: {wave: 16}
  mystery-path:
    data: {n: 4000, env_kwargs: {frame_size: 84}}
    train: {epochs: 50}       # 3,100 steps (the thesis: 18,750)
    eval: {wave: 16}
  searing-spotlights:
    data: {n: 10000, env_kwargs: {frame_size: 84}}
    train: {epochs: 20}       # 3,000 steps (the thesis: about 75,000)
    eval: {wave: 16}
