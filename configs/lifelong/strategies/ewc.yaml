# oEWC (thesis appendix A.1): Fisher multiplier 1e2 (tuned over 1e-2..1e6), online decay 1 (every bucket's Fisher
# is kept in the running sum). --ewc-lambda sets lam. The Fisher uses all of a bucket's steps (max_samples: null).
strategy_options:
  ewc:
    lam: 100.0
    gamma: 1.0
    max_samples: null
