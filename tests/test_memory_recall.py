"""How pairs map onto tokens: Searing Spotlights' E recalls every previous token, the other tasks' only observations."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from configs.keys import RECALL_TOKENS
from memory.config import build_config
from memory.data.reader import load_dataset
from memory.data.tasks import TASKS
from memory.data.writer import DatasetWriter
from memory.loss import AttentionTunerConfig
from memory.module import MemoryImitation
from memory.tokens import batch_expert_matrix, expert_matrix


def _old_expert(pairs_list, lengths, max_len, *, self_pairs):
    """The observation-only mapping as it was before tokens could be recalled, written out entry by entry."""
    E = torch.zeros(len(lengths), 2 * max_len, 2 * max_len)
    for b, pairs in enumerate(pairs_list):
        if self_pairs:
            for t in range(int(lengths[b])):
                E[b, 2 * t, 2 * t] = 1.0
        for p, q in pairs.tolist():
            E[b, 2 * q, 2 * p] = 1.0
    return E


def _all_previous(T):
    """Searing Spotlights' annotation: (p, q) for every p < q."""
    return np.asarray([(p, q) for q in range(T) for p in range(q)], dtype=np.int64).reshape(-1, 2)


def _dataset(root, task, trajectories, obs_shape=(4, 4, 3)):
    with DatasetWriter(root, task=task, obs_shape=obs_shape, num_actions=9) as w:
        for obs, actions, pairs in trajectories:
            w.add(obs, actions, pairs, seed=0, success=True)
    return load_dataset(root)


def _assert_all_previous_tokens(E, length):
    """Row o_q: ones on every token before it (o_p and a_p, p < q) and zeros from o_q on; action rows all zero."""
    for q in range(length):
        row = E[2 * q]
        assert torch.equal(row[: 2 * q], torch.ones(2 * q)), q
        assert not row[2 * q :].any(), q
        assert not E[2 * q + 1].any(), q


def test_tasks_declare_their_recall():
    assert TASKS["searing-spotlights"].recall == "tokens"
    for task in ("hallway", "ordering", "counting", "mortar-mayhem", "mystery-path"):
        assert TASKS[task].recall == "observations", task


def test_tokens_recall_sets_action_columns_before_q_only():
    E = expert_matrix(torch.tensor([[0, 2], [2, 2]]), 3, self_pairs=False, recall="tokens")
    assert sorted(map(tuple, E.nonzero().tolist())) == [(4, 0), (4, 1), (4, 4)]  # a_2 is after o_2: not set
    assert torch.equal(E[:, 1::2].sum(0), torch.tensor([1.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="recall"):
        expert_matrix(torch.tensor([[0, 2]]), 3, self_pairs=False, recall="actions")


def test_observation_recall_is_bit_identical_to_before():
    g = torch.Generator().manual_seed(0)
    lengths = torch.tensor([7, 4, 9])
    pairs_list = []
    for T in lengths.tolist():
        q = torch.randint(0, T, (12,), generator=g)
        p = (q - torch.randint(0, 4, (12,), generator=g)).clamp_min(0)
        pairs_list.append(torch.stack([p, q], 1))
    for self_pairs in (False, True):
        old = _old_expert(pairs_list, lengths, 9, self_pairs=self_pairs)
        assert torch.equal(batch_expert_matrix(pairs_list, lengths, 9, self_pairs=self_pairs), old)
        flags = torch.zeros(3, dtype=torch.bool)
        assert torch.equal(batch_expert_matrix(pairs_list, lengths, 9, self_pairs=self_pairs, recall=flags), old)


def test_searing_spotlights_expert_episode_recalls_every_previous_token(tmp_path):
    pytest.importorskip("memory_gym")
    from envs.memorygym import expert_episode

    episode = expert_episode("searing-spotlights", seed=0, env_kwargs={"frame_size": 42})
    T = len(episode)
    ds = _dataset(tmp_path / "ss", "searing-spotlights", [(episode.observations, episode.actions, episode.pairs)],
                  obs_shape=episode.observations.shape[1:])
    batch = ds.collate([0])
    assert batch[RECALL_TOKENS].tolist() == [True]
    E = AttentionTunerConfig().expert_targets(batch["pairs"], batch["length"], T, n_heads=2,
                                              recall_tokens=batch[RECALL_TOKENS])[0]
    _assert_all_previous_tokens(E, T)
    # A config that names the mapping wins over the task's.
    E_obs = AttentionTunerConfig(recall="observations").expert_targets(
        batch["pairs"], batch["length"], T, n_heads=2, recall_tokens=batch[RECALL_TOKENS])[0]
    assert not E_obs[:, 1::2].any() and torch.equal(E_obs[:, 0::2], E[:, 0::2])


def test_collated_batches_carry_the_task_recall_into_the_loss(tmp_path):
    rng = np.random.default_rng(0)
    lengths = (5, 3)
    trajectories = [(rng.integers(0, 255, (T, 42, 42, 3), dtype=np.uint8), rng.integers(0, 9, T), _all_previous(T))
                    for T in lengths]
    hallway = _dataset(tmp_path / "h", "hallway", trajectories, obs_shape=(42, 42, 3)).collate([0, 1])
    spotlights = _dataset(tmp_path / "s", "searing-spotlights", trajectories, obs_shape=(42, 42, 3)).collate([0, 1])
    assert hallway[RECALL_TOKENS].tolist() == [False, False]
    pairs_list = [torch.as_tensor(t[2]) for t in trajectories]
    old = _old_expert(pairs_list, torch.tensor(lengths), 5, self_pairs=False)
    for heads, n_heads in (("one", 2), ("split", 4)):
        cfg = AttentionTunerConfig(heads=heads)
        E_h = cfg.expert_targets(hallway["pairs"], hallway["length"], 5, n_heads=n_heads,
                                 recall_tokens=hallway[RECALL_TOKENS])
        E_s = cfg.expert_targets(spotlights["pairs"], spotlights["length"], 5, n_heads=n_heads,
                                 recall_tokens=spotlights[RECALL_TOKENS])
        if heads == "one":
            assert torch.equal(E_h, old)
            for b, T in enumerate(lengths):
                _assert_all_previous_tokens(E_s[b], T)
        else:  # every head's share of the pairs recalls tokens too, and the shares add up to the whole
            assert torch.equal(sum(E_h.values()), old)
            total = sum(E_s.values())
            for b, T in enumerate(lengths):
                _assert_all_previous_tokens(total[b], T)

    # The module reads the batch's flag: the same trajectories give a different memory loss under the two tasks.
    torch.manual_seed(0)
    module = MemoryImitation(model={"kind": "nature", "num_actions": 9, "obs_shape": [42, 42, 3], "d_model": 16,
                                    "n_layers": 1, "n_heads": 2, "d_ff": 32, "dropout": 0.0, "max_steps": 8})
    module.eval()
    with torch.no_grad():
        m_h, m_s = module.losses(hallway)["memory"], module.losses(spotlights)["memory"]
        del spotlights[RECALL_TOKENS]  # a batch without the flag maps onto observations, as before
        assert torch.equal(module.losses(spotlights)["memory"], m_h)
    assert not torch.isclose(m_h, m_s)


def test_searing_spotlights_small_tunes_one_head_and_the_split_stays_available():
    cfg = build_config(task="searing-spotlights", method="attention-tuner", preset="small")
    assert (cfg.tuner.heads, cfg.tuner.layers, cfg.tuner.head) == ("one", [0], 0)
    split = build_config(task="searing-spotlights", method="attention-tuner", preset="small",
                         overrides=["model.n_heads=4", "tuner.heads=split"])
    assert (split.tuner.heads, split.model.n_heads) == ("split", 4)


def test_the_recall_mapping_is_a_config_key_and_what_is_drawn_follows_it():
    from configs.errors import ConfigError
    from memory.annotate.frames import expert_preview
    from memory.plots import expert_of

    assert build_config(task="searing-spotlights", method="attention-tuner", preset="smoke").tuner.recall is None
    cfg = build_config(task="hallway", method="attention-tuner", preset="smoke", overrides=["tuner.recall=tokens"])
    assert cfg.tuner.recall == "tokens"
    assert AttentionTunerConfig(**{k: getattr(cfg.tuner, k) for k in ("lam", "recall")}).recall_of(None) == "tokens"
    with pytest.raises(ConfigError, match="tuner.recall"):
        build_config(task="hallway", method="attention-tuner", preset="smoke", overrides=["tuner.recall=actions"])
    pairs = _all_previous(4)
    drawn = expert_of(pairs, 4, self_pairs=False, recall="tokens")
    _assert_all_previous_tokens(drawn, 4)
    assert not expert_of(pairs, 4, self_pairs=False)[:, 1::2].any()
    preview = expert_preview(pairs.tolist(), 4, recall="tokens")
    assert sorted(map(tuple, preview["ones"])) == sorted(map(tuple, drawn.nonzero().tolist()))
    assert preview["recall"] == "tokens" and any(col % 2 for _, col in preview["ones"])
