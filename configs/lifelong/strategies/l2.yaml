# L2 toward the previous bucket's weights: penalty lam / 2 * ||theta - theta*||^2 (an example strategy, untuned).
strategy_options:
  l2:
    lam: 1.0
