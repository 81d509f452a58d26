# LTMB Hallway (thesis appendix): length 30, 5,000 expert trajectories; 300 epochs AttentionTuner, 600 vanilla.
data:
  n: 5000
  env_kwargs: {length: 30}
train:
  epochs_by_method: {attention-tuner: 300, vanilla: 600}
