# LTMB Counting (thesis appendix): length 20, 30% test rooms, 10% empty tiles, 10,000 expert trajectories;
# 600 epochs for both methods.
data:
  n: 10000
  env_kwargs: {length: 20, test_room_prob: 0.3, empty_tile_prob: 0.1}
train:
  epochs_by_method: {attention-tuner: 600, vanilla: 600}
