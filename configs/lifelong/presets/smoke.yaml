# A minute-long run that exercises every code path: a few demonstrations, one epoch per bucket, 2 episodes.
train:
  epochs_per_bucket: 1
  batch_size: 64
  lr: 1.0e-3
  hidden: 64
  log_every_n_steps: 1
data:
  demos_per_task: 3
  max_steps: 200
eval:
  episodes: 2
  max_steps: 50
strategy_overrides:
  multitask:
    train:
      epochs_per_bucket: 2
  # packnet: one retraining epoch after the prune (every code path, a minute).
  packnet:
    strategy_options:
      packnet:
        retrain_epochs: 1
