# Defaults of every lifelong run (thesis chapter 2 and appendix A.1). Size presets in presets/ override sizes only.
seed: 1
benchmark: cw10
strategies: [finetune]
data:
  demos_per_task: 100   # successful scripted trajectories per task
  max_steps: 200        # at most 200 steps each
  seed: 0
train:
  epochs_per_bucket: 250
  batch_size: 32
  lr: 1.0e-4
  betas: [0.9, 0.999]
  eps: 1.0e-8
  weight_decay: 0.0
  hidden: 512
  layers: 4
  observation_norm: none
  clip_actions: true
eval:
  episodes: 100
  max_steps: 200
  before_first: true
trainer:
  accelerator: auto
  devices: 1
  num_nodes: 1
  precision: 32-true
