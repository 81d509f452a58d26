# The thesis' settings (chapter 3 and its appendix: architecture, training hyperparameters, evaluation).
# Layers composed after this one: tasks/<task>.yaml, methods/<method>.yaml, presets/<preset>.yaml (and its
# per_task.<task> section), then the command line. Every key is documented in memory/config.py (MemoryConfig).
seed: 1
data:
  seed: 0                 # the dataset seed; every method and run seed trains on the same demonstrations
  val_fraction: 0.05      # held-out trajectories for teacher-forced accuracy
  annotated_fraction: 1.0
  annotation_noise: 0.0
  noise_q: false
model:
  d_model: 512
  n_layers: 4
  n_heads: 2
  d_ff: 2048
  dropout: 0.1
tuner:
  lam: 10.0               # memory loss multiplier (0 for the vanilla Transformer)
  layers: [0]             # the first layer ...
  heads: one              # ... one head of it (thesis: head 1 of layer 1)
  head: 0
  self_pairs: false       # no E[o_t, o_t] = 1 (the reference experts added them): they halve the recalled
                          # observation's weight; see memory/tokens.py for the Hallway measurement
  normalise: square       # the thesis/reference scale: BCE summed over valid entries / sum_b (2 T_b)^2 (memory/loss.py)
  rows: all
train:
  batch_size: 64
  lr: 1.0e-4
  betas: [0.9, 0.999]
  eps: 1.0e-8
  weight_decay: 0.0
trainer:
  accelerator: auto
eval:
  trials: 1000
  wave: 64
  every_n_epochs: 0
