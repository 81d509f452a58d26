# LTMB Ordering (thesis appendix): length 50, 5,000 expert trajectories; 300 epochs AttentionTuner, 600 vanilla.
data:
  n: 5000
  env_kwargs: {length: 50}
train:
  epochs_by_method: {attention-tuner: 300, vanilla: 600}
