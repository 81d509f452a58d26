# Memory Gym Mystery Path Grid (thesis appendix): origin and goal hidden, other settings at Memory Gym's defaults
# (128 steps at most), 4,000 expert trajectories; 300 epochs for both methods.
data:
  n: 4000
  env_kwargs: {show_origin: false, show_goal: false}
train:
  epochs_by_method: {attention-tuner: 300, vanilla: 300}
