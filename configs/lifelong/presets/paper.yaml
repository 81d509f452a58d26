# The thesis exactly (appendix A.1): 250 epochs per task at batch 32, lr 1e-4, Adam(0.9, 0.999, 1e-8),
# 100 demonstrations per task, 100 evaluation episodes per task; Multitask 500 epochs over all tasks.
train:
  epochs_per_bucket: 250
  batch_size: 32
  lr: 1.0e-4
data:
  demos_per_task: 100
eval:
  episodes: 100
strategy_overrides:
  multitask:
    train:
      epochs_per_bucket: 500
  # packnet: 125 retraining epochs after the prune (thesis appendix A.1).
  packnet:
    strategy_options:
      packnet:
        retrain_epochs: 125
  # tdgr, cril: 300 epochs per task (thesis appendix A.1; DGR keeps 250); the generator's defaults are the thesis'.
  tdgr:
    train:
      epochs_per_bucket: 300
  cril:
    train:
      epochs_per_bucket: 300
