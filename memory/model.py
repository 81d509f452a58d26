"""The causal Transformer policy of AttentionTuner (thesis chapter 3 and its appendix architecture listings).

Tokens interleave ``o_0, a_0, o_1, a_1, ...`` (positions from :mod:`memory.tokens`). Observation tokens come from an
observation embedder, action tokens from :class:`memory.embedders.ActionEmbedder`; timestep ``t``'s sinusoidal
encoding is added to both of its tokens, then LayerNorm and dropout. Post-norm layers follow
(``x = norm1(x + attn(x)); x = norm2(x + ff(x))``, ``ff = Linear ReLU Linear Dropout``), and a linear head at each
observation token ``o_t`` gives the logits of ``a_t``. Causal attention alone keeps real tokens from seeing padding
(padding is always at the end), so no key-padding mask is needed and every layer stays on the fused kernel.

Examples:
    >>> model = build_model("minigrid", num_actions=4, d_model=32, n_layers=1, n_heads=2, d_ff=64)
    >>> obs = torch.zeros(2, 5, 7, 7, 3, dtype=torch.long)
    >>> model(obs, torch.zeros(2, 5, dtype=torch.long), torch.tensor([5, 3])).shape
    torch.Size([2, 5, 4])
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor, nn

from memory.attention import CausalSelfAttention, LayerKV
from memory.cache import CacheBudget
from memory.embedders import ActionEmbedder, MinigridEmbedder, NatureCNN
from memory.tokens import step_mask

__all__ = ["MemoryTransformer", "TransformerLayer", "KVCache", "build_model", "sinusoidal_encoding"]


def sinusoidal_encoding(n_positions: int, d_model: int) -> Tensor:
    """``[n_positions, d_model]`` sine/cosine encodings (Vaswani et al. 2017), sines on even channels."""
    if d_model % 2:
        raise ValueError(f"d_model must be even for sinusoidal encodings, got {d_model}")
    position = torch.arange(n_positions, dtype=torch.float32)[:, None]
    div = torch.exp(torch.arange(0, d_model, 2, dtype=torch.float32) * (-math.log(10000.0) / d_model))
    pe = torch.zeros(n_positions, d_model)
    pe[:, 0::2] = torch.sin(position * div)
    pe[:, 1::2] = torch.cos(position * div)
    return pe


@dataclass
class KVCache:
    """Incremental-decoding state of a batch of episodes that advance in lock step.

    Attributes:
        layers: one :class:`LayerKV` per Transformer layer.
        steps: observations consumed so far (the timestep of the next observation).
        batch_size: number of episodes.
        budget: at most this many cached tokens, the rest evicted (:class:`memory.cache.CacheBudget`); None keeps
            every token.
        scores: ``[B, length]`` each cached token's eviction score (with a budget).
        positions: ``[B, length]`` each cached token's position in the episode (``2t`` for ``o_t``, ``2t + 1`` for
            ``a_t``; with a budget).
        queries: ``{(layer, head): [d_head]}`` the recall queries of a budget with ``score="key"``, else None.
    """

    layers: list[LayerKV]
    batch_size: int
    steps: int = 0
    budget: CacheBudget | None = None
    scores: Tensor | None = None
    positions: Tensor | None = None
    queries: dict[tuple[int, int], Tensor] | None = None

    @property
    def length(self) -> int:
        """Tokens cached now (the same in every layer)."""
        return self.layers[0].length if self.layers else 0

    def select(self, index: Tensor) -> None:
        """Keep only the episodes in ``index`` (a long or bool tensor over the batch), e.g. to drop finished ones."""
        index = torch.as_tensor(index)
        if index.dtype == torch.bool:
            index = index.nonzero().squeeze(1)
        for layer in self.layers:
            layer.select(index)
        if self.scores is not None:
            self.scores, self.positions = self.scores[index], self.positions[index]
        self.batch_size = len(index)

    def make_room(self, n_new: int) -> None:
        """With a budget, evict tokens so that ``n_new`` more fit in it (see :mod:`memory.cache`)."""
        length = self.length
        if self.budget is None or length + n_new <= self.budget.tokens:
            return
        index = self.budget.keep_index(self.scores, length, self.budget.tokens - n_new)
        for layer in self.layers:
            layer.keep(index)
        self.scores, self.positions = self.scores.gather(1, index), self.positions.gather(1, index)

    def add_scores(self, positions: Tensor, received: Tensor | None, initial: Tensor | None = None) -> None:
        """Record the new tokens' ``positions`` ``[B, n]`` (their scores starting at ``initial`` ``[B, n]``, else 0)
        and add ``received`` ``[B, length]`` attention (or None)."""
        B, n = positions.shape
        if self.scores is None:
            self.scores = positions.new_zeros((B, 0), dtype=torch.float32)
            self.positions = positions.new_zeros((B, 0))
        new = self.scores.new_zeros(B, n) if initial is None else initial.float()
        self.scores = torch.cat([self.scores, new], dim=1)
        self.positions = torch.cat([self.positions, positions], dim=1)
        if received is not None:
            received = received.float()
            self.scores = (torch.maximum(self.scores, received) if self.budget.score != "sum"
                           else self.scores + received)


class TransformerLayer(nn.Module):
    """One post-norm layer: ``x = norm1(x + attn(x)); x = norm2(x + ff(x))``, ``ff = Linear ReLU Linear Dropout``."""

    def __init__(self, *, d_model: int, n_heads: int, d_ff: int, dropout: float) -> None:
        super().__init__()
        self.self_attention = CausalSelfAttention(d_model, n_heads)
        self.norm1 = nn.LayerNorm(d_model)
        self.feedforward = nn.Sequential(
            nn.Linear(d_model, d_ff), nn.ReLU(), nn.Linear(d_ff, d_model), nn.Dropout(dropout)
        )
        self.norm2 = nn.LayerNorm(d_model)

    def forward(self, x: Tensor, cache: LayerKV | None = None, *, last_only: bool = False) -> Tensor:
        """``[B, L, d_model]`` -> ``[B, L, d_model]`` (``[B, 1, d_model]``, the last token's, with ``last_only``)."""
        h = self.self_attention(x, cache, last_only=last_only)
        x = self.norm1((x[:, -1:] if last_only else x) + h)
        return self.norm2(x + self.feedforward(x))


class MemoryTransformer(nn.Module):
    """Causal Transformer over interleaved observation and action tokens, predicting ``a_t`` at ``o_t``.

    Args:
        obs_embedder: maps ``[N, *obs_shape]`` to ``[N, d_model]`` (see :mod:`memory.embedders`).
        num_actions: size of the discrete action set.
        d_model: token width (thesis: 512).
        n_layers: number of layers (thesis: 4).
        n_heads: heads per layer (thesis: 2; 4 for the split loss on Searing Spotlights).
        d_ff: feed-forward width (thesis: 2048).
        dropout: dropout on the embeddings and after each feed-forward block (thesis: 0.1).
        max_steps: longest episode the positional table covers.
    """

    def __init__(
        self,
        *,
        obs_embedder: nn.Module,
        num_actions: int,
        d_model: int = 512,
        n_layers: int = 4,
        n_heads: int = 2,
        d_ff: int = 2048,
        dropout: float = 0.1,
        max_steps: int = 1024,
    ) -> None:
        super().__init__()
        self.num_actions, self.d_model, self.n_layers, self.n_heads = num_actions, d_model, n_layers, n_heads
        self.max_steps = max_steps
        self.obs_embedder = obs_embedder
        self.action_embedder = ActionEmbedder(num_actions, d_model)
        self.register_buffer("positional_encoding", sinusoidal_encoding(max_steps, d_model), persistent=False)
        self.embedding_norm = nn.LayerNorm(d_model)
        self.dropout = nn.Dropout(dropout)
        self.layers = nn.ModuleList(
            TransformerLayer(d_model=d_model, n_heads=n_heads, d_ff=d_ff, dropout=dropout) for _ in range(n_layers)
        )
        self.output = nn.Linear(d_model, num_actions)

    def _check_steps(self, n: int) -> None:
        if n > self.max_steps:
            raise ValueError(f"{n} steps exceed max_steps={self.max_steps} of the positional encoding")

    def _tokens(self, x: Tensor) -> Tensor:
        return self.dropout(self.embedding_norm(x))

    def forward(self, obs: Tensor, actions: Tensor, lengths: Tensor) -> Tensor:
        """Teacher-forced logits for every step.

        Args:
            obs: ``[B, T, *obs_shape]`` observations, padded after each trajectory's end (padding is never read).
            actions: ``[B, T]`` int64 actions taken (the input tokens ``a_t``); padded entries are ignored.
            lengths: ``[B]`` int64 real steps per trajectory.

        Returns:
            ``[B, T, num_actions]`` logits of ``a_t`` from the ``o_t`` token; entries past ``lengths`` are
            meaningless and must be masked by the loss.
        """
        B, T = actions.shape
        self._check_steps(T)
        real = step_mask(lengths.to(actions.device), T)
        # The CNN dominates the cost: embed real steps only and scatter them back.
        obs_emb = self.obs_embedder(obs[real])
        obs_tokens = obs_emb.new_zeros(B, T, self.d_model).index_put((real,), obs_emb)
        act_tokens = self.action_embedder(actions.masked_fill(~real, 0))
        pe = self.positional_encoding[:T]
        x = torch.stack([obs_tokens + pe, act_tokens + pe], dim=2).reshape(B, 2 * T, self.d_model)
        x = self._tokens(x)
        for layer in self.layers:
            x = layer(x)
        return self.output(x[:, 0::2])

    def init_cache(self, batch_size: int, *, max_steps: int | None = None,
                   budget: CacheBudget | None = None) -> KVCache:
        """An empty cache for ``batch_size`` episodes that will be stepped together with :meth:`step`.

        ``max_steps`` (the longest episode, at most the model's ``max_steps``) sizes its storage once, where that
        takes at most 256 MB; past it, or without it, storage grows by doubling. ``budget`` bounds the cached
        tokens (:class:`memory.cache.CacheBudget`; None: every token is kept); its storage is sized to it.
        """
        capacity = 0
        tokens = 2 * min(int(max_steps), self.max_steps) if max_steps is not None else None
        queries = None
        if budget is not None:
            budget.scoring_heads(self.n_layers, self.n_heads)  # names a head the model has
            if budget.policy == "attention" and budget.score == "key":
                queries = budget.query_table(self.n_layers, self.n_heads)
                d_head = self.layers[0].self_attention.d_head
                if any(q.numel() != d_head for q in queries.values()):
                    raise ValueError(f"the cache's recall queries are not of this model's head width {d_head}")
            tokens = budget.tokens if tokens is None else min(tokens, budget.tokens)
        if tokens is not None and 2 * self.n_layers * batch_size * tokens * self.d_model * 4 <= 256 << 20:
            capacity = tokens
        return KVCache(layers=[LayerKV(capacity=capacity) for _ in self.layers], batch_size=batch_size,
                       budget=budget, queries=queries)

    def step(self, obs_t: Tensor, cache: KVCache, prev_action: Tensor | None = None) -> Tensor:
        """Incremental decoding: append ``a_{t-1}`` (when given) and ``o_t`` to the cache; return logits of ``a_t``.

        Matches :meth:`forward` on the same history (in eval mode) up to float rounding.

        Args:
            obs_t: ``[B, *obs_shape]`` current observations.
            cache: from :meth:`init_cache`; updated in place.
            prev_action: ``[B]`` int64 actions taken at ``t - 1``; ``None`` exactly at the first step.

        Returns:
            ``[B, num_actions]`` logits.
        """
        t = cache.steps
        if (prev_action is None) != (t == 0):
            raise ValueError(
                "prev_action must be None at the first step and given at every later step "
                f"(cache has consumed {t} steps)"
            )
        if obs_t.shape[0] != cache.batch_size:
            raise ValueError(f"obs_t has batch {obs_t.shape[0]} but the cache holds {cache.batch_size} episodes")
        self._check_steps(t + 1)
        pe = self.positional_encoding
        tokens = [self.obs_embedder(obs_t) + pe[t]]
        if prev_action is not None:
            tokens.insert(0, self.action_embedder(prev_action) + pe[t - 1])
        x = self._tokens(torch.stack(tokens, dim=1))
        budget, received, handles = cache.budget, [], []
        by_key = cache.queries is not None
        if budget is not None:
            cache.make_room(len(tokens))
        if budget is not None and not by_key:

            relative = budget.score == "relative"

            def hook(module: nn.Module, probs: dict[int, Tensor]) -> None:
                # each scoring head's largest attention from this step's queries, to every cached token; relative:
                # times the number of tokens each query attends over (causal: the cache before it, and itself)
                for p in probs.values():
                    if relative:
                        length = p.shape[-1]
                        p = p * torch.arange(length - p.shape[1] + 1, length + 1, device=p.device,
                                             dtype=p.dtype)[:, None]
                    received.append(p.amax(dim=1))

            for l, heads in budget.scoring_heads(self.n_layers, self.n_heads).items():
                handles.append(self.layers[l].self_attention.register_attention_hook(heads, hook))
        last = len(self.layers) - 1
        try:
            for i, (layer, kv) in enumerate(zip(self.layers, cache.layers)):
                # a_{t-1}'s output after the last layer feeds nothing (later tokens read only the cached keys/values)
                x = layer(x, kv, last_only=i == last)
        finally:
            for handle in handles:
                handle.remove()
        if budget is not None:
            first = 2 * t - (len(tokens) - 1)
            positions = torch.arange(first, 2 * t + 1, device=x.device).expand(x.shape[0], len(tokens))
            if by_key:  # the new tokens' keys against each scoring head's recall query, their score for good
                n = len(tokens)
                keys = [cache.layers[l].k[:, h, cache.length - n: cache.length] @ q.to(x.device, x.dtype)
                        / math.sqrt(q.numel()) for (l, h), q in cache.queries.items()]
                cache.add_scores(positions, None, initial=torch.stack(keys).mean(0))
            else:
                cache.add_scores(positions, torch.stack(received).mean(0) if received else None)
        cache.steps = t + 1
        return self.output(x[:, -1])


def build_model(kind: Literal["minigrid", "nature"], *, num_actions: int, obs_shape: Sequence[int] | None = None,
                **sizes) -> MemoryTransformer:
    """The thesis' model with the embedder for a benchmark.

    Args:
        kind: ``"minigrid"`` (LTMB: 7x7x3 Minigrid view) or ``"nature"`` (Memory Gym: 84x84 RGB, Nature CNN).
        num_actions: size of the discrete action set.
        obs_shape: one observation's shape (a dataset's ``obs_shape``); None for the kind's usual one. The Nature CNN
            takes any square RGB frame of at least 36 pixels (Memory Gym's ``frame_size=42``).
        **sizes: keyword arguments of :class:`MemoryTransformer` (``d_model``, ``n_layers``, ``n_heads``, ``d_ff``,
            ``dropout``, ``max_steps``), and for ``"nature"`` ``cnn_memory_format`` (:class:`NatureCNN`'s
            ``memory_format``; ``benchmarks/cnn_speed.py`` measures the choices).
    """
    d_model = sizes.get("d_model", 512)
    memory_format = sizes.pop("cnn_memory_format", "auto")
    if kind == "minigrid":
        if obs_shape is not None and tuple(obs_shape) != (7, 7, 3):
            raise ValueError(f"the minigrid embedder takes (7, 7, 3) observations, got obs_shape={tuple(obs_shape)}")
        embedder: nn.Module = MinigridEmbedder(d_model)
    elif kind == "nature":
        shape = (84, 84, 3) if obs_shape is None else tuple(int(s) for s in obs_shape)
        if len(shape) != 3 or shape[0] != shape[1] or shape[2] != 3:
            raise ValueError(f"the nature embedder takes square RGB frames [S, S, 3], got obs_shape={shape}")
        embedder = NatureCNN(d_model, frame_size=shape[0], memory_format=memory_format)
    else:
        raise ValueError(f"kind must be one of ['minigrid', 'nature'], got {kind!r}")
    return MemoryTransformer(obs_embedder=embedder, num_actions=num_actions, **sizes)
