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
  # Memory Gym: frames halved to 42x42 (frame_size, 2x2 block means; the Nature CNN then needs about a tenth of its
  # 84x84 multiply-adds), the thesis' settings otherwise. Mortar Mayhem: 8, 9 or 10 commands drawn at every reset
  # (thesis: always 10; with a fixed count each command's frame sits at a fixed offset that the small vanilla
  # Transformer's positional code finds on its own, and it solved the task too), 1,000 demonstrations (thesis
  # 4,000), 200 epochs for both methods (3,000 steps of 64) in bfloat16 mixed precision (1.5x faster a step on
  # this CPU's AMX; memory.fit warns where the CPU would emulate it), evaluated at the epoch with the lowest
  # held-out imitation loss. At 135 epochs in 32-bit AttentionTuner reached 96.3% (seed 1) and 97.4% (seed 2) but
  # 74.4% (seed 3, still improving); at 200 epochs, bf16: 98.4%, 98.8%, 91.3% (seeds 1-3). Vanilla at 135
  # epochs, seed 1: 0.4% (it memorises the demonstrations). See the README. Mystery Path: the thesis' 4,000 demonstrations, 30 epochs;
  # Searing Spotlights: 10,000 (thesis 40,000), 10 epochs (neither calibrated: seed 1 reached 49.5% and 2.6%, see
  # the README; Searing Spotlights took 48.4 min alone on 2 threads with an empty cache). eval.wave 16: each env
  # is a process of its own.
  mortar-mayhem:
    data: {n: 1000, env_kwargs: {command_count: [8, 9, 10], frame_size: 42}}
    train: {epochs: 200, precision: bf16-mixed, select: val-loss}  # val-loss: the final weights of seed 1 (135
                                            # epochs) sat in a held-out loss spike (0.0055 against 0.0007-0.0012 a
                                            # few epochs before; 87.9%, with 93-96% at most other checkpoints)
    eval: {wave: 16}
  mystery-path:
    data: {n: 4000, env_kwargs: {frame_size: 42}}
    train: {epochs: 30}
    eval: {wave: 16}
  searing-spotlights:
    data: {n: 10000, env_kwargs: {frame_size: 42}}
    train: {epochs: 10}
    eval: {wave: 16}
