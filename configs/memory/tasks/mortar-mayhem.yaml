# Memory Gym Mortar Mayhem Grid (thesis appendix): 10 commands, other settings at Memory Gym's defaults, 4,000 expert
# trajectories of 118 steps; 300 epochs AttentionTuner, 600 vanilla. env_kwargs are Memory Gym reset parameters.
data:
  n: 4000
  env_kwargs: {command_count: [10]}
train:
  epochs_by_method: {attention-tuner: 300, vanilla: 600}
