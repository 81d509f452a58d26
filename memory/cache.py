"""A bounded key-value cache for rollouts: at most ``tokens`` cached tokens, the rest evicted.

A Transformer policy keeps the keys and values of every past token, so memory and step cost grow with the episode;
a robot that works for hours cannot afford that. With a :class:`CacheBudget` the cache of
:meth:`memory.model.MemoryTransformer.step` holds at most ``tokens`` tokens. Before the tokens of a new step are
appended it makes room: the ``window`` most recent tokens always stay, and the remaining places go to

- ``policy="recency"``: the next most recent tokens (a sliding window of ``tokens``);
- ``policy="attention"``: the older tokens with the highest score, where a token's score is the largest attention
  probability (``score="max"``) or the sum of them (``"sum"``) it has received so far from the scoring heads' queries,
  or the largest of them relative to uniform attention (``"relative"``: the probability times the number of tokens
  the query attended over, so 1 is an even share). ``"max"`` favours the first tokens of an episode, which take large
  shares while the cache holds few tokens; ``"relative"`` does not. ``"key"`` scores a token once, when it enters,
  by how strongly the scoring heads would attend to it from a recall: its key against each head's *recall query*,
  the mean query of that head at the recall steps ``q`` of the memory dependency pairs ``(p, q)``, ``p < q``, of
  training demonstrations (:func:`recall_queries`). A score of attention received so far knows a token only once
  something has attended to it, which on a task that recalls long after it shows (Mortar Mayhem) is too late; the
  key is known at once.

The scoring heads (``heads``) are ``[(layer, head), ...]``; the default ``(0, 0)`` is the head AttentionTuner tunes
(the thesis' layer 1, head 1), which its memory loss teaches to attend to the observations that will be needed. A
vanilla model scored by the same head, or by ``heads="all"`` (every head of every layer, their mean), is the
comparison. Every layer keeps the same token positions, so a kept token is kept whole. Positions are encoded in the
tokens themselves (the model adds its positional code before the first layer), so eviction needs no re-indexing;
the episode is still bounded by the model's ``max_steps``.

With ``tokens`` at least the episode's ``2T`` tokens nothing is ever evicted and the logits are those of the full
cache (tested).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor

from configs.errors import OptionError

__all__ = ["BudgetError", "CacheBudget", "POLICIES", "SCORES", "recall_queries"]

POLICIES = ("recency", "attention")
SCORES = ("max", "sum", "relative", "key")


class BudgetError(OptionError):
    """A :class:`CacheBudget` setting no budget can have; ``option`` names it (``tokens``, ``policy``, ...)."""


@dataclass(frozen=True)
class CacheBudget:
    """How many tokens a rollout's cache may hold and which ones it keeps (see the module docstring).

    Args:
        tokens: the most tokens cached at any time (at least 2: one step appends ``a_{t-1}`` and ``o_t``).
        policy: ``"recency"`` or ``"attention"``.
        window: the most recent tokens that are always kept (default ``tokens // 2``, at most ``tokens - 2``).
        heads: the scoring heads, ``[(layer, head), ...]`` or ``"all"``; only read by ``policy="attention"``.
        score: ``"max"``, ``"sum"`` or ``"relative"`` (the largest share against an even one) of the attention a
            token has received, or ``"key"`` (its key against the recall queries).
        queries: with ``score="key"``, each scoring head's recall query, ``((layer, head, (q_1, ..., q_d)), ...)``
            (:meth:`with_queries`; a rollout refuses a ``"key"`` budget without them).
    """

    tokens: int
    policy: Literal["recency", "attention"] = "attention"
    window: int | None = None
    heads: tuple[tuple[int, int], ...] | Literal["all"] = ((0, 0),)
    score: Literal["max", "sum", "relative", "key"] = "max"
    queries: tuple[tuple[int, int, tuple[float, ...]], ...] = ()

    def __post_init__(self) -> None:
        if isinstance(self.tokens, bool) or not isinstance(self.tokens, int) or self.tokens < 2:
            raise BudgetError("tokens", "cache tokens must be an integer >= 2 (a step appends two tokens), got "
                              f"{self.tokens!r}")
        if self.policy not in POLICIES:
            raise BudgetError("policy", f"cache policy must be one of {', '.join(POLICIES)}, got {self.policy!r}")
        if self.score not in SCORES:
            raise BudgetError("score", f"cache score must be one of {', '.join(SCORES)}, got {self.score!r}")
        window = min(self.tokens // 2, self.tokens - 2) if self.window is None else self.window
        if not 0 <= window <= self.tokens - 2:
            raise BudgetError("window", f"cache window must be in [0, tokens - 2 = {self.tokens - 2}], got "
                              f"{self.window!r}")
        object.__setattr__(self, "window", int(window))
        if self.heads != "all":
            heads = tuple((int(l), int(h)) for l, h in self.heads)
            if not heads:
                raise BudgetError("heads", "cache heads must name at least one (layer, head), or be 'all'")
            object.__setattr__(self, "heads", heads)

    def with_queries(self, queries: dict[tuple[int, int], Tensor]) -> CacheBudget:
        """This budget with the recall queries ``{(layer, head): [d_head]}`` of :func:`recall_queries`."""
        import dataclasses

        return dataclasses.replace(self, queries=tuple((int(l), int(h), tuple(float(x) for x in q.tolist()))
                                                       for (l, h), q in sorted(queries.items())))

    def query_table(self, n_layers: int, n_heads: int) -> dict[tuple[int, int], Tensor]:
        """``{(layer, head): [d_head]}`` the recall queries of every scoring head (``score="key"``).

        Raises:
            ValueError: a scoring head has none (the budget was not given them, or for other heads).
        """
        have = {(l, h): torch.tensor(q) for l, h, q in self.queries}
        wanted = [(l, h) for l, hs in self.scoring_heads(n_layers, n_heads).items() for h in hs]
        missing = [lh for lh in wanted if lh not in have]
        if missing:
            raise ValueError(f"cache score 'key' needs the recall query of every scoring head, and (layer "
                             f"{missing[0][0]}, head {missing[0][1]}) has none: give the budget "
                             "with_queries(recall_queries(model, demonstrations, heads))")
        return {lh: have[lh] for lh in wanted}

    @property
    def label(self) -> str:
        """A short name for reports: ``attention-16``, ``recency-8``."""
        return f"{self.policy}-{self.tokens}"

    def scoring_heads(self, n_layers: int, n_heads: int) -> dict[int, tuple[int, ...]]:
        """``{layer: (head, ...)}`` whose attention scores the tokens (empty for ``recency``)."""
        if self.policy != "attention":
            return {}
        pairs = ([(l, h) for l in range(n_layers) for h in range(n_heads)] if self.heads == "all" else self.heads)
        by_layer: dict[int, list[int]] = {}
        for l, h in pairs:
            if not (0 <= l < n_layers and 0 <= h < n_heads):
                raise ValueError(f"cache scoring head (layer {l}, head {h}) is not in a model of {n_layers} layers "
                                 f"of {n_heads} heads")
            by_layer.setdefault(l, []).append(h)
        return {l: tuple(sorted(set(hs))) for l, hs in by_layer.items()}

    def keep_index(self, scores: Tensor, length: int, keep: int) -> Tensor:
        """``[B, keep]`` sorted positions of the ``length`` cached tokens that stay when room is made.

        Args:
            scores: ``[B, length]`` the tokens' scores (ignored by ``recency``).
            length: tokens cached now.
            keep: how many stay (``< length``).
        """
        B = scores.shape[0]
        window = min(self.window, keep)
        recent = torch.arange(length - window, length, device=scores.device).expand(B, window)
        older = keep - window
        if self.policy == "recency" or older == 0:
            chosen = torch.arange(length - keep, length - window, device=scores.device).expand(B, older)
        else:
            # the highest-scored of the tokens before the window; ties go to the earlier token (stable order)
            chosen = torch.sort(scores[:, : length - window], dim=1, descending=True, stable=True).indices[:, :older]
        return torch.cat([chosen, recent], dim=1).sort(dim=1).values


def recall_queries(model, batches, heads: dict[int, tuple[int, ...]]) -> dict[tuple[int, int], Tensor]:
    """Each head's mean query at the recall steps of the demonstrations' memory dependency pairs (``score="key"``).

    A teacher-forced pass of ``model`` (a :class:`memory.model.MemoryTransformer`, in eval mode) over each collated
    batch of demonstrations (:meth:`memory.data.reader.DemoDataset.collate`); for every pair ``(p, q)`` with
    ``p < q`` the query of head ``h`` of layer ``l`` at the ``o_q`` token, averaged over all pairs of all batches.

    Args:
        batches: collated batches (an iterable, so that long episodes can come a few at a time).
        heads: ``{layer: (head, ...)}`` (:meth:`CacheBudget.scoring_heads`).

    Returns:
        ``{(layer, head): [d_head]}`` float32 on the CPU.

    Raises:
        ValueError: the demonstrations have no pair with ``p < q`` (nothing is recalled in them).
    """
    from configs.keys import ACTION, LENGTH, OBS, PAIRS

    sums: dict[tuple[int, int], Tensor] = {}
    count = 0
    inputs: dict[int, Tensor] = {}
    handles = [model.layers[l].register_forward_pre_hook(lambda m, a, l=l: inputs.__setitem__(l, a[0]))
               for l in heads]
    try:
        for batch in batches:
            pairs = batch[PAIRS]
            rows = (pairs[..., 0] >= 0) & (pairs[..., 0] < pairs[..., 1])
            if not rows.any():
                continue
            episode = torch.arange(pairs.shape[0])[:, None].expand(pairs.shape[:2])[rows]
            token = 2 * pairs[..., 1][rows]
            with torch.inference_mode():
                model(batch[OBS], batch[ACTION], batch[LENGTH])
                for l, hs in heads.items():
                    att = model.layers[l].self_attention
                    x = inputs[l][episode.to(inputs[l].device), token.to(inputs[l].device)]  # the o_q inputs
                    q = att.in_proj(x)[:, : att.d_model].view(-1, att.n_heads, att.d_head).float().cpu()
                    for h in hs:
                        sums[(l, h)] = sums.get((l, h), 0) + q[:, h].sum(0)
            count += int(rows.sum())
    finally:
        for handle in handles:
            handle.remove()
    if not count:
        raise ValueError("the demonstrations have no memory dependency pair (p, q) with p < q to take recall "
                         "queries from")
    return {lh: total / count for lh, total in sums.items()}
