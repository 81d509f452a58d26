# The vanilla Transformer: the same model and code path with lam = 0 (the memory BCE is logged, never trained on).
tuner:
  lam: 0.0
