# Under an hour per run on 2 CPU cores (this machine), keeping the thesis' effect on Hallway. Changed from the thesis
# (and nothing about the method): shorter tasks, a smaller model (d_model 128, 2 layers, ff 512), no dropout (the
# thesis has 0.1; at d_model 128 its noise on the embeddings is over ten times the start-room object's share of the
# o_1 token, and no run with it left the chance plateau here; its effect alone was not isolated), lr 1e-3 (1e-4 does
# not leave the chance plateau in this budget) with the gradient norm clipped at 1, fewer epochs (the same budget for
# both methods), 1,000 eval trials.
# Calibration and measured numbers: see the README (memory, small preset).
model:
  d_model: 128
  n_layers: 2
  n_heads: 2
  d_ff: 512
  dropout: 0.0
train:
  lr: 1.0e-3
  batch_size: 64
  gradient_clip_val: 1.0  # not in the thesis: leaving the plateau at lr 1e-3 once ended in a loss spike (seed 1, no
                          # clipping: back to chance at step 1,709); with it the same seed left at about 1,650
                          # (plateau gradient norms are 0.1-0.25, so it only acts on spikes)
eval:
  trials: 1000
  every_n_epochs: 5
  trials_during_training: 200
per_task:
  hallway:
    data: {n: 6000, env_kwargs: {length: 5}}
    train: {epochs: 40}       # 3,600 steps; AttentionTuner seed 1: off the plateau at ~1,650, 97.9% at the end
  ordering:
    data: {n: 3000, env_kwargs: {length: 10}}
    train: {epochs: 40}
  counting:
    data: {n: 4000, env_kwargs: {length: 5, test_room_prob: 0.3, empty_tile_prob: 0.1}}
    train: {epochs: 40}
