"""Causal self-attention with the fused kernel, and a hook that captures chosen heads' attention probabilities.

Fused attention (``scaled_dot_product_attention``) never materialises the attention weights, and PyTorch's
``nn.TransformerEncoderLayer`` fast path skips submodule hooks; so the capture is built into our own attention layer:
every head always runs through the fused kernel, and only the heads somebody asked for get their softmax
probabilities computed explicitly, on the side, from the same queries and keys. The layer's output is therefore
bitwise the same with or without a capture, and the captured maps carry gradients to the query and key projections
(what AttentionTuner's loss needs). Mathematically the gradient equals that of a model whose output uses the captured
probabilities, because both are ``softmax(QK^T / sqrt(d_k))`` (there is no attention dropout in the thesis' model).

Examples:
    >>> attn = CausalSelfAttention(d_model=8, n_heads=2)
    >>> with AttentionCapture(attn, heads=[(0, 1)]) as cap:
    ...     y = attn(torch.randn(3, 5, 8))
    >>> cap.maps[(0, 1)].shape
    torch.Size([3, 5, 5])
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.utils.hooks import RemovableHandle

__all__ = ["CausalSelfAttention", "AttentionCapture", "LayerKV", "attention_layers"]

AttentionHook = Callable[["CausalSelfAttention", dict[int, Tensor]], None]


@dataclass
class LayerKV:
    """Keys and values one attention layer has seen so far, ``[B, H, capacity, d_head]``, filled up to ``length``.

    Storage is allocated once for ``capacity`` tokens when that is known (a rollout's longest episode) and grows
    by doubling past it, so appending one token is amortised O(1) copies either way.
    """

    k: Tensor | None = None
    v: Tensor | None = None
    length: int = 0
    capacity: int = 0

    def append(self, k: Tensor, v: Tensor) -> tuple[Tensor, Tensor]:
        """Append ``[B, H, L, d_head]`` keys and values; return views of everything stored so far."""
        n = k.shape[2]
        if self.k is None:
            cap = self.capacity if self.capacity >= n else max(16, n)
            self.k = k.new_empty(*k.shape[:2], cap, k.shape[3])
            self.v = v.new_empty(*v.shape[:2], cap, v.shape[3])
        elif self.length + n > self.k.shape[2]:
            cap = max(2 * self.k.shape[2], self.length + n)
            k_new = self.k.new_empty(*self.k.shape[:2], cap, self.k.shape[3])
            v_new = self.v.new_empty(*self.v.shape[:2], cap, self.v.shape[3])
            k_new[:, :, : self.length] = self.k[:, :, : self.length]
            v_new[:, :, : self.length] = self.v[:, :, : self.length]
            self.k, self.v = k_new, v_new
        self.k[:, :, self.length : self.length + n] = k
        self.v[:, :, self.length : self.length + n] = v
        self.length += n
        return self.k[:, :, : self.length], self.v[:, :, : self.length]

    def select(self, index: Tensor) -> None:
        """Keep only the batch rows in ``index`` (e.g. drop finished episodes)."""
        if self.k is not None:
            self.k, self.v = self.k[index], self.v[index]

    def keep(self, index: Tensor) -> None:
        """Keep only the cached tokens at ``index`` (``[B, n]`` positions per row, in order); evict the rest."""
        if self.k is None:
            return
        n = index.shape[1]
        idx = index[:, None, :, None].expand(-1, self.k.shape[1], -1, self.k.shape[3])
        self.k[:, :, :n] = self.k[:, :, : self.length].gather(2, idx)
        self.v[:, :, :n] = self.v[:, :, : self.length].gather(2, idx)
        self.length = n


def _causal_mask(n_query: int, n_key: int, device) -> Tensor:
    """Bool ``[n_query, n_key]``: the queries are the last ``n_query`` of ``n_key`` positions."""
    q = torch.arange(n_key - n_query, n_key, device=device)
    return torch.arange(n_key, device=device)[None, :] <= q[:, None]


class CausalSelfAttention(nn.Module):
    """Multi-head causal self-attention (the thesis' ``nn.MultiheadAttention`` with a causal mask, no dropout).

    Args:
        d_model: width of the tokens.
        n_heads: number of heads; ``d_model`` must be divisible by it.

    Shapes:
        ``forward(x [B, L, d_model], cache: LayerKV | None) -> [B, L, d_model]``. Without a cache the ``L`` tokens
        attend causally among themselves; with one they are appended after the cached tokens and attend to those and
        causally to each other. ``last_only=True`` returns ``[B, 1, d_model]``, the last token's output alone
        (every token's keys and values are still computed and cached).
    """

    def __init__(self, d_model: int, n_heads: int) -> None:
        super().__init__()
        if d_model % n_heads:
            raise ValueError(f"d_model={d_model} is not divisible by n_heads={n_heads}")
        self.d_model, self.n_heads, self.d_head = d_model, n_heads, d_model // n_heads
        self.in_proj = nn.Linear(d_model, 3 * d_model)
        self.out_proj = nn.Linear(d_model, d_model)
        self._attention_hooks: OrderedDict[int, tuple[tuple[int, ...], AttentionHook]] = OrderedDict()
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Initialise as ``nn.MultiheadAttention`` (the thesis' layer): Xavier-uniform in-projection, zero biases."""
        nn.init.xavier_uniform_(self.in_proj.weight)
        nn.init.zeros_(self.in_proj.bias)
        self.out_proj.reset_parameters()
        nn.init.zeros_(self.out_proj.bias)

    def register_attention_hook(self, heads: Iterable[int], hook: AttentionHook) -> RemovableHandle:
        """Ask for the softmax probabilities of ``heads`` on every forward pass.

        Args:
            heads: head indices (from 0).
            hook: called as ``hook(module, {head: probs [B, L_query, L_key]})`` after each forward; the
                probabilities are part of the autograd graph.

        Returns:
            a handle whose ``remove()`` stops the capture (the layer then computes no weights at all).
        """
        heads = tuple(sorted(set(int(h) for h in heads)))
        for h in heads:
            if not 0 <= h < self.n_heads:
                raise ValueError(f"head {h} out of range for a layer with {self.n_heads} heads")
        handle = RemovableHandle(self._attention_hooks)
        self._attention_hooks[handle.id] = (heads, hook)
        return handle

    def forward(self, x: Tensor, cache: LayerKV | None = None, *, last_only: bool = False) -> Tensor:
        B, L, _ = x.shape
        q, k, v = self.in_proj(x).view(B, L, 3, self.n_heads, self.d_head).permute(2, 0, 3, 1, 4).unbind(0)
        if cache is not None:
            k, v = cache.append(k, v)
        if last_only:  # the last token sees every key: no mask
            q, L = q[:, :, -1:], 1
        S = k.shape[2]
        if S == L:
            out = F.scaled_dot_product_attention(q, k, v, is_causal=True)
        elif L == 1:  # one new token sees everything before it
            out = F.scaled_dot_product_attention(q, k, v)
        else:  # is_causal aligns top-left; new tokens after a cache need the bottom-right mask
            out = F.scaled_dot_product_attention(q, k, v, attn_mask=_causal_mask(L, S, x.device))
        if self._attention_hooks:
            self._run_hooks(q, k, None if L == 1 else _causal_mask(L, S, x.device))
        return self.out_proj(out.transpose(1, 2).reshape(B, L, self.d_model))

    def _run_hooks(self, q: Tensor, k: Tensor, mask: Tensor | None) -> None:
        heads = sorted({h for hs, _ in self._attention_hooks.values() for h in hs})
        idx = torch.tensor(heads, device=q.device)
        scores = q.index_select(1, idx) @ k.index_select(1, idx).transpose(-2, -1) / math.sqrt(self.d_head)
        if mask is not None:
            scores = scores.masked_fill(~mask, float("-inf"))
        probs = scores.softmax(dim=-1)
        by_head = {h: probs[:, i] for i, h in enumerate(heads)}
        for hs, hook in list(self._attention_hooks.values()):
            hook(self, {h: by_head[h] for h in hs})


def attention_layers(model: nn.Module) -> list[CausalSelfAttention]:
    """The model's :class:`CausalSelfAttention` modules in registration order; list index = layer index."""
    return [m for m in model.modules() if isinstance(m, CausalSelfAttention)]


class AttentionCapture:
    """Record the softmax attention probabilities of chosen ``(layer, head)`` pairs during forward passes.

    Works on any module built from :class:`CausalSelfAttention` layers; layer ``l`` is the ``l``-th such module in
    registration order (for :class:`memory.model.MemoryTransformer`, ``model.layers[l]``). Layers and heads count
    from 0: the thesis' "head 1 of layer 1" is ``(0, 0)``. Heads that are not captured keep the fused path and no
    weights are computed for them; captured heads' outputs are unchanged too (see the module docstring).

    Args:
        model: the model (or a single attention layer).
        heads: ``[(layer, head), ...]`` or ``"all"``.

    Attributes:
        maps: ``{(layer, head): Tensor [B, L_query, L_key]}`` from the most recent forward pass inside the context,
            with gradients when autograd is on. For a full-sequence forward of ``T`` steps this is ``[B, 2T, 2T]``
            with zeros above the diagonal.

    Examples:
        >>> from memory.model import build_model  # doctest: +SKIP
        >>> with AttentionCapture(model, heads=[(0, 0)]) as cap:  # doctest: +SKIP
        ...     logits = model(obs, actions, lengths)
        >>> A = cap.maps[(0, 0)]  # doctest: +SKIP
    """

    def __init__(self, model: nn.Module, heads: Sequence[tuple[int, int]] | Literal["all"]) -> None:
        self.layers = attention_layers(model)
        if not self.layers:
            raise ValueError("the model has no CausalSelfAttention layers to capture")
        if heads == "all":
            heads = [(l, h) for l, layer in enumerate(self.layers) for h in range(layer.n_heads)]
        self.heads = [(int(l), int(h)) for l, h in heads]
        for l, h in self.heads:
            if not 0 <= l < len(self.layers):
                raise ValueError(f"layer {l} out of range: the model has {len(self.layers)} attention layers")
            if not 0 <= h < self.layers[l].n_heads:
                raise ValueError(f"head {h} out of range: layer {l} has {self.layers[l].n_heads} heads")
        self.maps: dict[tuple[int, int], Tensor] = {}
        self._handles: list[RemovableHandle] = []

    def __enter__(self) -> AttentionCapture:
        if self._handles:
            raise RuntimeError("this AttentionCapture is already active")
        self.maps = {}
        by_layer: dict[int, list[int]] = {}
        for l, h in self.heads:
            by_layer.setdefault(l, []).append(h)
        for l, hs in by_layer.items():
            self._handles.append(self.layers[l].register_attention_hook(hs, self._recorder(l)))
        return self

    def __exit__(self, *exc) -> None:
        for handle in self._handles:
            handle.remove()
        self._handles = []

    def _recorder(self, layer: int) -> AttentionHook:
        def record(module: CausalSelfAttention, probs: dict[int, Tensor]) -> None:
            for h, p in probs.items():
                self.maps[(layer, h)] = p

        return record
