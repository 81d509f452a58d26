"""Finetune: train on the current bucket only (thesis section 2.5.3, the lower baseline).

This is the base behaviour of the stream; the strategy adds nothing, which makes it a good template.
"""

from __future__ import annotations

from lifelong.strategy import Strategy


class FinetuneStrategy(Strategy):
    """Train on the current bucket's data only; catastrophic forgetting is expected."""

    name = "finetune"
