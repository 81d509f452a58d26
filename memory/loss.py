"""Imitation loss and the AttentionTuner memory loss (thesis chapter 3, eq. "memloss").

``L = L_IL + lam * L_memory``: ``L_IL`` is the negative log-likelihood of the expert's actions over real steps;
``L_memory`` is a binary cross-entropy between a captured head's softmax attention probabilities ``A`` and the expert
matrix ``E`` (:mod:`memory.tokens`).

Normalisation. The thesis writes the BCE as a mean over all ``n^2`` entries, and the reference code averaged over the
unpadded square, upper triangle included. Above the diagonal a causal softmax is exactly 0 and so is ``E``: those
entries add nothing to the sum and nothing to the gradient, they only scale the loss by about 1/2. Every preset
(``configs/memory/base.yaml``) and the config dataclass use ``normalise="square"``: the thesis' and reference code's
scale (``sum / sum_b (2 T_b)^2``), so ``lam = 10`` weighs the memory loss exactly as the thesis did.
``normalise="causal"`` averages over the valid causal entries only, pooled over the batch: the mean BCE per entry the
loss actually constrains, about twice "square" for long sequences (so the same ``lam`` weighs it about twice as much).
(A Hallway measurement of the tuned head's loss: ``docs/results/notes.md#preset-calibration-notes``.) With
several heads the per-head losses are averaged, as in the reference code, so ``lam`` means the same for one head or
many.

Examples:
    >>> cfg = AttentionTunerConfig()  # lam 10 on head (0, 0), no self-pairs
    >>> cfg.capture_heads(n_layers=4, n_heads=2)
    [(0, 0)]
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor

from memory.tokens import (
    RECALL_MODES,
    batch_expert_matrix,
    step_mask,
    valid_attention_mask,
)

__all__ = [
    "imitation_loss",
    "attention_tuner_loss",
    "split_pairs_across_heads",
    "AttentionTunerConfig",
]

Head = tuple[int, int]


def imitation_loss(logits: Tensor, actions: Tensor, lengths: Tensor) -> Tensor:
    """Negative log-likelihood of the expert's actions, averaged over the real steps of the batch.

    Args:
        logits: ``[B, T, num_actions]``.
        actions: ``[B, T]`` int64 expert actions (padded entries ignored).
        lengths: ``[B]`` real steps per trajectory.
    """
    real = step_mask(lengths.to(logits.device), actions.shape[1])
    return F.cross_entropy(logits[real], actions[real])


def attention_tuner_loss(
    maps: Mapping[Head, Tensor],
    expert: Tensor | Mapping[Head, Tensor],
    valid: Tensor,
    *,
    normalise: Literal["causal", "square"] = "causal",
    lengths: Tensor | None = None,
    annotated: Tensor | None = None,
    eps: float = 1e-6,
) -> Tensor:
    """Binary cross-entropy between captured attention maps and the expert matrix (not yet scaled by ``lam``).

    Args:
        maps: ``{(layer, head): A [B, 2T, 2T]}`` softmax probabilities, e.g. ``AttentionCapture.maps``.
        expert: ``E [B, 2T, 2T]`` for every head, or ``{(layer, head): E}`` per head (the split option).
        valid: bool ``[B, 2T, 2T]`` entries to score, from :func:`memory.tokens.valid_attention_mask`.
        normalise: ``"causal"`` (mean over valid entries, pooled over the batch) or ``"square"`` (the same sum
            divided by ``sum_b (2 T_b)^2``, the thesis' ``1/n^2``; needs ``lengths``). See the module docstring.
        lengths: ``[B]`` real steps per trajectory, for ``normalise="square"``.
        annotated: optional bool ``[B]``; trajectories without annotations contribute nothing, to the sum or the
            count (the thesis' fraction ablation: those train on the imitation loss only).
        eps: probabilities are clamped to ``[eps, 1 - eps]`` so the logs stay finite.

    Returns:
        scalar, the mean over heads. Zero (still attached to the graph) when nothing is valid.
    """
    if not maps:
        raise ValueError("no captured attention maps: was the forward pass run inside AttentionCapture?")
    keep = None if annotated is None else annotated.to(valid.device).bool()
    if keep is not None:
        valid = valid & keep[:, None, None]
    if normalise == "causal":
        denom = valid.sum()
    elif normalise == "square":
        if lengths is None:
            raise ValueError("normalise='square' needs lengths=")
        squares = (2 * lengths.to(valid.device).float()) ** 2
        denom = (squares if keep is None else squares * keep).sum()
    else:
        raise ValueError(f"normalise must be 'causal' or 'square', got {normalise!r}")
    weight = valid.float()
    losses = []
    for head, A in maps.items():
        E = expert[head] if isinstance(expert, Mapping) else expert
        A = A.float().clamp(eps, 1 - eps)  # float32: 1 - 1e-6 rounds to 1 in half precision
        E = E.to(A.device, A.dtype)
        bce = -(E * torch.log(A) + (1 - E) * torch.log1p(-A))
        losses.append((bce * weight).sum() / denom.clamp_min(1))
    return torch.stack(losses).mean()


def split_pairs_across_heads(
    pairs: Tensor, n_heads: int, *, mode: Literal["interleave", "contiguous"] = "interleave"
) -> list[Tensor]:
    """Partition one trajectory's pairs among heads (the thesis' split memory loss, Searing Spotlights, 4 heads).

    Each query step ``q`` keeps its keys in every head's share: with ``"interleave"`` (default) the ``k``-th key of
    ``q`` in ascending ``p`` goes to head ``k % n_heads``, so every head gets an evenly spread, sparser subset of the
    same rows; with ``"contiguous"`` the keys of ``q`` are cut into ``n_heads`` consecutive blocks (head 0 the
    oldest). Either way the shares are disjoint and their union is ``pairs`` (duplicates removed).

    Args:
        pairs: ``[K, 2]`` int64 ``(p, q)``.
        n_heads: number of shares.
        mode: how keys of one query are dealt out.

    Returns:
        ``n_heads`` tensors ``[K_h, 2]``.

    Examples:
        >>> split_pairs_across_heads(torch.tensor([[0, 3], [1, 3], [2, 3]]), 2)
        [tensor([[0, 3],
                [2, 3]]), tensor([[1, 3]])]
    """
    pairs = torch.as_tensor(pairs, dtype=torch.long).reshape(-1, 2)
    if len(pairs) == 0:
        return [pairs.clone() for _ in range(n_heads)]
    pairs = torch.unique(pairs[:, [1, 0]], dim=0)[:, [1, 0]]  # deduplicated, sorted by q then p
    _, query, count = torch.unique_consecutive(pairs[:, 1], return_inverse=True, return_counts=True)
    start = torch.cumsum(count, 0) - count  # index of each query's first key
    rank = torch.arange(len(pairs)) - start[query]  # position of the key among its query's keys
    if mode == "interleave":
        share = rank % n_heads
    elif mode == "contiguous":
        share = rank * n_heads // count[query]
    else:
        raise ValueError(f"mode must be 'interleave' or 'contiguous', got {mode!r}")
    return [pairs[share == h] for h in range(n_heads)]


@dataclass(frozen=True)
class AttentionTunerConfig:
    """Where and how strongly the memory loss is applied.

    Args:
        lam: weight of the memory loss (thesis: 10; 0 gives the vanilla Transformer).
        layers: layers the loss is applied to (thesis default: the first, ``(0,)``).
        heads: ``"one"`` (head ``head`` of each layer in ``layers``), ``"all"`` heads of those layers with the same
            ``E``, or ``"split"``: the pairs dealt out across the heads with :func:`split_pairs_across_heads`.
        head: the head for ``heads="one"`` (thesis: head 1, i.e. index 0).
        self_pairs: add ``E[o_t, o_t] = 1`` for every real step (the reference experts did). Off by default: they
            halve the recalled observation's weight in the tuned head, and on Hallway the policy did not leave the
            chance plateau with them in the time the run without them needed (see :mod:`memory.tokens`).
        normalise: BCE normalisation, see :func:`attention_tuner_loss`.
        rows: which query rows are scored, see :func:`memory.tokens.valid_attention_mask`.
        split_mode: how :func:`split_pairs_across_heads` deals keys out.
        recall: how pairs map onto tokens (:func:`memory.tokens.batch_expert_matrix`): ``"observations"``,
            ``"tokens"`` (``o_p`` and ``a_p``), or ``None`` (default): the task's annotator setting, which a collated
            batch carries as ``recall_tokens`` (:attr:`memory.data.tasks.TaskSpec.recall`; Searing Spotlights: tokens).
    """

    lam: float = 10.0
    layers: tuple[int, ...] = (0,)
    heads: Literal["one", "all", "split"] = "one"
    head: int = 0
    self_pairs: bool = False
    normalise: Literal["causal", "square"] = "square"
    rows: Literal["all", "obs"] = "all"
    split_mode: Literal["interleave", "contiguous"] = "interleave"
    recall: Literal["observations", "tokens"] | None = None

    def __post_init__(self) -> None:
        if self.heads not in ("one", "all", "split"):
            raise ValueError(f"heads must be 'one', 'all' or 'split', got {self.heads!r}")
        if self.recall is not None and self.recall not in RECALL_MODES:
            raise ValueError(f"recall must be one of {', '.join(RECALL_MODES)} or None, got {self.recall!r}")
        object.__setattr__(self, "layers", tuple(int(l) for l in self.layers))

    @property
    def enabled(self) -> bool:
        """False for the vanilla Transformer (``lam == 0``): nothing needs capturing."""
        return self.lam != 0

    def capture_heads(self, *, n_layers: int, n_heads: int) -> list[Head]:
        """The ``(layer, head)`` pairs to pass to :class:`memory.attention.AttentionCapture`."""
        for l in self.layers:
            if not 0 <= l < n_layers:
                raise ValueError(f"layer {l} out of range for {n_layers} layers")
        if self.heads == "one":
            if not 0 <= self.head < n_heads:
                raise ValueError(f"head {self.head} out of range for {n_heads} heads")
            return [(l, self.head) for l in self.layers]
        return [(l, h) for l in self.layers for h in range(n_heads)]

    def recall_of(self, recall_tokens: Tensor | None) -> str | Tensor:
        """The ``recall`` argument of :func:`memory.tokens.batch_expert_matrix`: this config's, else the batch's."""
        if self.recall is not None:
            return self.recall
        return recall_tokens if recall_tokens is not None else "observations"

    def expert_targets(
        self,
        pairs_list: Sequence[Tensor] | Tensor,
        lengths: Tensor,
        max_len: int,
        *,
        n_heads: int,
        recall_tokens: Tensor | None = None,
    ) -> Tensor | dict[Head, Tensor]:
        """``E`` for the batch: one ``[B, 2T, 2T]`` tensor, or ``{(layer, head): E}`` when ``heads="split"``.

        ``pairs_list`` is a list of ``[K_b, 2]`` or a collated ``[B, K_max, 2]`` padded with -1 (see
        :func:`memory.tokens.batch_expert_matrix`). E is built on the device of ``lengths``. ``recall_tokens`` is a
        collated batch's per-trajectory flag (:data:`configs.keys.RECALL_TOKENS`), used when ``recall`` is None.

        With ``"split"`` every head's share gets the self-pairs too (so each head has a target in every row).
        """
        recall = self.recall_of(recall_tokens)
        if self.heads != "split":
            return batch_expert_matrix(pairs_list, lengths, max_len, self_pairs=self.self_pairs, recall=recall)
        if isinstance(pairs_list, Tensor):  # padded [B, K_max, 2], rows of -1 are padding
            pairs_list = [row[(row != -1).all(-1)] for row in pairs_list]
        shares = [split_pairs_across_heads(p, n_heads, mode=self.split_mode) for p in pairs_list]
        per_head = {
            h: batch_expert_matrix([s[h] for s in shares], lengths, max_len, self_pairs=self.self_pairs, recall=recall)
            for h in range(n_heads)
        }
        return {(l, h): per_head[h] for l in self.layers for h in range(n_heads)}

    def valid(self, lengths: Tensor, max_len: int) -> Tensor:
        """The valid-entry mask for this config (see :func:`memory.tokens.valid_attention_mask`)."""
        return valid_attention_mask(lengths, max_len, rows=self.rows)

    def loss(
        self,
        maps: Mapping[Head, Tensor],
        pairs_list: Sequence[Tensor] | Tensor,
        lengths: Tensor,
        *,
        n_heads: int,
        annotated: Tensor | None = None,
        recall_tokens: Tensor | None = None,
    ) -> Tensor:
        """``lam * attention_tuner_loss(...)`` built from the batch's pairs: the term to add to the imitation loss.

        Args:
            maps: captured maps of a full-sequence forward, ``[B, 2T, 2T]`` each.
            pairs_list: list of ``[K_b, 2]`` or padded ``[B, K_max, 2]`` (-1 rows are padding).
            lengths: ``[B]`` real steps.
            n_heads: heads per layer of the model (for ``heads="split"``).
            annotated: optional bool ``[B]``, trajectories whose pairs count.
            recall_tokens: optional bool ``[B]``, the batch's recall flags (see :meth:`expert_targets`).
        """
        first = next(iter(maps.values()))
        max_len, device = first.shape[-1] // 2, first.device
        lengths = lengths.to(device)
        expert = self.expert_targets(pairs_list, lengths, max_len, n_heads=n_heads, recall_tokens=recall_tokens)
        valid = self.valid(lengths, max_len)
        return self.lam * attention_tuner_loss(
            maps, expert, valid, normalise=self.normalise, lengths=lengths, annotated=annotated
        )
