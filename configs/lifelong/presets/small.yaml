# Sized for 2 CPU cores: CW10 Finetune in well under 2 hours. Calibration on this machine: with 30 epochs per
# task at batch 256 the learner needs lr 1e-3 (1e-4 underfits). Multitask passes over all tasks' data 60 times
# (the thesis' 2:1 ratio of multitask to per-task epochs).
train:
  epochs_per_bucket: 30
  batch_size: 256
  lr: 1.0e-3
data:
  demos_per_task: 100
eval:
  episodes: 30
strategy_overrides:
  multitask:
    train:
      epochs_per_bucket: 60
  # packnet: retrain half the bucket's epochs after the prune (the thesis' 125 of 250, here 15 of 30).
  packnet:
    strategy_options:
      packnet:
        retrain_epochs: 15
  # ewc: the Fisher of each bucket from 2,048 of its steps (per-sample gradients cost ~5 ms a step on a core).
  ewc:
    strategy_options:
      ewc:
        max_samples: 2048
