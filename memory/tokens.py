"""Timesteps to token positions, and the expert attention matrix E built from memory dependency pairs.

This is the one place that knows how a trajectory becomes a token sequence. Tokens interleave observations and
actions, ``o_0, a_0, o_1, a_1, ...``, so timestep ``t`` owns tokens ``2t`` (its observation) and ``2t + 1`` (its
action). A trajectory of ``T`` steps is ``2T`` tokens.

A memory dependency pair ``(p, q)``, ``p <= q``, in timestep indices, says that observation ``o_p`` is recalled to
choose the action at ``q`` (Yue, "Learning to Use Memory", thesis chapter 3). The action ``a_q`` is predicted from the
``o_q`` token, so the pair becomes one entry of the token-level expert matrix::

    E[obs_position(q), obs_position(p)] = 1        # query row o_q, key column o_p

Design decisions (documented here because the data pipeline, the loss and the plots all depend on them):

- **Self-pairs.** With ``self_pairs=True`` every real step ``t`` also gets ``E[o_t, o_t] = 1``, as the reference
  experts annotated. The default (:class:`memory.loss.AttentionTunerConfig`, ``configs/memory/base.yaml``, every
  preset) is **off**: with them a decision row has two ones, the BCE optimum is 0.5 on ``o_p`` and 0.5 on ``o_q``, and
  the recalled observation gets only half of the tuned head's output, next to a copy of ``o_q`` the residual stream
  already carries. The Hallway measurement: ``docs/results/notes.md#preset-calibration-notes``. Rows without a
  pair then have an all-zero target, which a softmax row cannot reach: the BCE's minimum on such a row is uniform
  attention, a bounded pull that carries no content, so those rows stay in the loss (``rows="obs"`` drops the
  action rows). The functions here take the flag explicitly.
- **Recall of tokens.** ``recall="observations"`` (every task but one) maps a pair onto the ``o_p`` column only.
  ``recall="tokens"`` also sets ``E[o_q, a_p] = 1`` for a pair with ``p < q``: the recalled step is its observation
  *and* the action taken there. Searing Spotlights needs it (:data:`memory.data.tasks.TASKS` sets it per task): in
  the dark the agent's position is its start plus every move it has made since, so the thesis' annotator attends to all
  previous tokens, actions included (appendix, "Sample expert attention heatmaps"), and with the observation-only
  mapping every action column of its E would be a 0 target pulling the head off the moves. For ``p == q`` the action
  ``a_q`` comes after ``o_q`` and is out of the causal window, so only ``o_q`` is set.
- **Valid entries.** The BCE runs over every *causal, unpadded* token pair: query ``i`` and key ``j`` with
  ``j <= i < 2 * length``. Entries above the diagonal are exactly zero in a causal softmax and carry no gradient, so
  they are left out rather than diluting the mean; padded rows and columns are left out because they are not part of
  the trajectory. Query rows of action tokens are included, as in the reference implementation (their target is
  all zeros, which pulls the captured head towards spreading the action tokens' attention instead of letting them
  copy the observation rows); ``rows="obs"`` keeps only observation query rows.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
from torch import Tensor

__all__ = [
    "obs_position",
    "action_position",
    "timestep_of",
    "step_mask",
    "expert_matrix",
    "batch_expert_matrix",
    "valid_attention_mask",
    "RECALL_MODES",
]

Recall = Literal["observations", "tokens"]
RECALL_MODES: tuple[str, ...] = ("observations", "tokens")


def obs_position(t):
    """Token position of observation ``o_t`` (int or integer tensor)."""
    return 2 * t


def action_position(t):
    """Token position of action ``a_t`` (int or integer tensor)."""
    return 2 * t + 1


def timestep_of(position):
    """Timestep that owns token ``position`` (inverse of :func:`obs_position` and :func:`action_position`)."""
    return position // 2


def step_mask(lengths: Tensor, max_len: int) -> Tensor:
    """Bool ``[B, max_len]``: True on the real (unpadded) steps of each trajectory."""
    return torch.arange(max_len, device=lengths.device) < lengths[:, None]


def _flatten_pairs(pairs_list: Sequence[Tensor] | Tensor, batch_size: int) -> tuple[Tensor, Tensor, Tensor]:
    """``(trajectory, p, q)`` of every pair in a list of ``[K_b, 2]`` or a padded ``[B, K_max, 2]`` (-1 = padding)."""
    if isinstance(pairs_list, Tensor) and pairs_list.ndim == 3:
        if pairs_list.shape[0] != batch_size or pairs_list.shape[2] != 2:
            raise ValueError(f"padded pairs must have shape [{batch_size}, K, 2], got {tuple(pairs_list.shape)}")
        pairs = pairs_list.long()
        keep = (pairs != -1).any(-1)  # a row is padding only when both entries are -1
        b = torch.arange(batch_size, device=pairs.device)[:, None].expand(pairs.shape[:2])
        pair_index = torch.arange(pairs.shape[1], device=pairs.device).expand(pairs.shape[:2])
        return b[keep], pair_index[keep], pairs[keep]
    if len(pairs_list) != batch_size:
        raise ValueError(f"{len(pairs_list)} pair sets for {batch_size} trajectories")
    flat = [torch.as_tensor(p, dtype=torch.long).reshape(-1, 2) for p in pairs_list]
    device = flat[0].device if flat else None
    b = torch.cat([torch.full((len(p),), i, dtype=torch.long, device=device) for i, p in enumerate(flat)])
    pair_index = torch.cat([torch.arange(len(p), device=device) for p in flat])
    return b, pair_index, torch.cat(flat) if flat else torch.zeros(0, 2, dtype=torch.long)


def expert_matrix(pairs: Tensor, length: int, *, self_pairs: bool, recall: Recall = "observations") -> Tensor:
    """Token-level expert attention matrix of one trajectory.

    Args:
        pairs: ``[K, 2]`` int64 memory dependency pairs ``(p, q)`` in timesteps, ``0 <= p <= q < length``.
        length: number of steps ``T`` of the trajectory.
        self_pairs: also set ``E[o_t, o_t] = 1`` for every step (see the module docstring).
        recall: ``"tokens"`` also sets ``E[o_q, a_p] = 1`` for every pair with ``p < q`` (see the module docstring).

    Returns:
        ``[2T, 2T]`` float tensor with ``E[obs_position(q), obs_position(p)] = 1`` for every pair, zeros elsewhere.

    Examples:
        >>> E = expert_matrix(torch.tensor([[0, 2]]), 3, self_pairs=False)
        >>> E.nonzero().tolist()
        [[4, 0]]
    """
    pairs = torch.as_tensor(pairs, dtype=torch.long)
    return batch_expert_matrix(
        [pairs], torch.tensor([length], device=pairs.device), length, self_pairs=self_pairs, recall=recall
    )[0]


def batch_expert_matrix(
    pairs_list: Sequence[Tensor] | Tensor,
    lengths: Tensor,
    max_len: int,
    *,
    self_pairs: bool,
    recall: Recall | Tensor = "observations",
) -> Tensor:
    """Expert matrices of a padded batch.

    Args:
        pairs_list: one ``[K_b, 2]`` tensor of pairs per trajectory (``K_b`` may be 0), or the padded ``[B, K_max, 2]``
            tensor of a collated batch, whose rows of ``-1`` are padding.
        lengths: ``[B]`` int64 steps per trajectory.
        max_len: padded number of steps ``T`` (``>= lengths.max()``).
        self_pairs: also set ``E[o_t, o_t] = 1`` on every real step.
        recall: ``"observations"`` or ``"tokens"`` for the whole batch, or a bool ``[B]`` tensor, True where a
            trajectory's pairs recall tokens (a collated batch's ``recall_tokens``; see the module docstring).

    Returns:
        ``[B, 2T, 2T]`` float tensor on the device of ``lengths``; padded rows and columns are zero.

    Raises:
        ValueError: naming the trajectory and pair, for a pair outside ``0 <= p <= q < length``.
    """
    lengths = torch.as_tensor(lengths, dtype=torch.long)
    B, device = len(lengths), lengths.device
    if B and int(lengths.max()) > max_len:
        raise ValueError(f"a trajectory has {int(lengths.max())} steps, more than max_len={max_len}")
    b, k, pairs = (x.to(device) for x in _flatten_pairs(pairs_list, B))
    p, q = pairs[:, 0], pairs[:, 1]
    bad = (p < 0) | (p > q) | (q >= lengths[b])
    if bad.any():
        i = int(bad.nonzero()[0, 0])
        raise ValueError(
            f"pair {int(k[i])} of trajectory {int(b[i])} (p={int(p[i])}, q={int(q[i])}) is invalid for a trajectory "
            f"of {int(lengths[b[i]])} steps: need 0 <= p <= q < length"
        )
    E = torch.zeros(B, 2 * max_len, 2 * max_len, device=device)
    if self_pairs:
        diag = obs_position(torch.arange(max_len, device=device))
        E[:, diag, diag] = step_mask(lengths, max_len).float()
    E[b, obs_position(q), obs_position(p)] = 1.0
    if isinstance(recall, Tensor):
        tokens = recall.to(device=device, dtype=torch.bool).reshape(-1)
        if len(tokens) != B:
            raise ValueError(f"recall holds {len(tokens)} flags for {B} trajectories")
    elif recall in RECALL_MODES:
        tokens = torch.full((B,), recall == "tokens", dtype=torch.bool, device=device)
    else:
        raise ValueError(f"recall must be one of {', '.join(RECALL_MODES)}, got {recall!r}")
    act = tokens[b] & (p < q)
    E[b[act], obs_position(q[act]), action_position(p[act])] = 1.0
    return E


def valid_attention_mask(
    lengths: Tensor, max_len: int, *, rows: Literal["all", "obs"] = "all"
) -> Tensor:
    """Entries of the attention map the AttentionTuner BCE runs over.

    Args:
        lengths: ``[B]`` int64 steps per trajectory.
        max_len: padded number of steps ``T``.
        rows: ``"all"`` (default) keeps every causal, unpadded query-key pair; ``"obs"`` keeps only query rows of
            observation tokens (the rows that carry the pairs).

    Returns:
        bool ``[B, 2T, 2T]``, True where ``key <= query < 2 * length`` (and, for ``"obs"``, the query is an ``o_t``).
    """
    lengths = torch.as_tensor(lengths, dtype=torch.long)
    n = 2 * max_len
    idx = torch.arange(n, device=lengths.device)
    real = idx[None, :] < 2 * lengths[:, None]  # [B, n]
    causal = idx[None, :] <= idx[:, None]  # [n(query), n(key)]
    valid = causal[None] & real[:, :, None] & real[:, None, :]
    if rows == "obs":
        valid &= (idx % 2 == 0)[None, :, None]
    elif rows != "all":
        raise ValueError(f"rows must be 'all' or 'obs', got {rows!r}")
    return valid
