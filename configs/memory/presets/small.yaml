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
    data: {n: 6000, env_kwargs: {length: 10}}
    train: {epochs: 40}       # 3,600 steps. Length 10, seed 1: AttentionTuner off the chance plateau by step 1,799
                              # (43%), 94% at 2,249; vanilla still at chance (4.5%) at 2,249. At length 5 vanilla
                              # also solved it (100% at 3,600, seed 1): too short a hall to need the memory loss.
  ordering:
    data: {n: 3000, env_kwargs: {length: 10}}
    train: {epochs: 100}      # 4,500 steps. Length 10 (28 steps an episode), seed 1, AttentionTuner: 14% at step 899,
                              # 57.8% (1,000 trials) at 1,800 (40 epochs, 8.4 min on the idle machine), 90.1% at 4,500.
  counting:
    data: {n: 4000, env_kwargs: {length: 5, test_room_prob: 0.3, empty_tile_prob: 0.1}}
    train: {epochs: 40}       # 2,400 steps, 10.4 min. Seed 1, AttentionTuner: 55.8% where guessing every test room
                              # succeeds 52.2% of the time (0.85^4); the thesis' models do not solve Counting either.
  # Memory Gym (frames are 84x84x3 through the Nature CNN, about 1.5 ms a frame forward and backward on one core,
  # so frames per epoch set the time). Mortar Mayhem: the thesis' 10 commands, each shown one frame (thesis: 3
  # frames, then 1 blank), 3 steps to reach each tile and 1 check step (thesis: 6 and 2): 50 steps an episode
  # instead of 118; 3,000 demonstrations, 15 epochs for both methods (675 steps of 64). With 4 commands (19 steps)
  # both methods reached 100% (seed 1), so 4 commands did not show the effect. Mystery Path and Searing
  # Spotlights keep the thesis' settings with fewer demonstrations and epochs (not calibrated). eval.wave 16: each
  # env is a process of its own.
  mortar-mayhem:
    data: {n: 3000, env_kwargs: {command_count: [10], frame_size: 42}}
    train: {epochs: 15}
    eval: {wave: 16}
  mystery-path:
    data: {n: 4000, env_kwargs: {frame_size: 42}}
    train: {epochs: 30}
    eval: {wave: 16}
  searing-spotlights:
    data: {n: 10000, env_kwargs: {frame_size: 42}}
    train: {epochs: 10}
    eval: {wave: 16}
