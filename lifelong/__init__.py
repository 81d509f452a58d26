"""Continual imitation learning on a stream of buckets (thesis chapter 2).

* :mod:`lifelong.stream`: a stream is a list of buckets (mixtures of task parts) with epoch ranges; the bucket is
  a pure function of the epoch.
* :mod:`lifelong.data`: demonstrations -> per-bucket TensorDicts and replay buffers -> each epoch's batches, mixed
  with strategies' batch sources in fixed proportions; the keys of every TensorDict.
* :mod:`lifelong.learner`: the behavioural-cloning MLP (a LightningModule).
* :mod:`lifelong.strategy`: the strategy contract and the dispatcher of bucket and task events.
* :mod:`lifelong.metrics`: Continual World metrics on the success matrix (its columns the tasks, or a strategy's
  stream positions).
* :mod:`lifelong.config`: the typed config composed from ``configs/lifelong/``.
* :mod:`lifelong.fit` (``python -m lifelong.fit``) and :mod:`lifelong.reference` (``python -m lifelong.reference``):
  the front doors, the only modules here that import ``callbacks/``.
"""
