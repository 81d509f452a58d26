# PackNet (thesis appendix A.1): prune 75% of the free weights after each bucket, then retrain 125 epochs. The
# retraining epochs are a size: the presets' strategy_overrides.packnet sections scale them with the bucket's epochs.
strategy_options:
  packnet:
    prune: 0.75
    retrain_epochs: 125
