"""The memory Transformer, its attention capture and the AttentionTuner loss, at smoke sizes."""

from __future__ import annotations

import pytest
import torch

from memory.attention import AttentionCapture, CausalSelfAttention
from memory.embedders import ActionEmbedder, MinigridEmbedder, NatureCNN
from memory.loss import AttentionTunerConfig, attention_tuner_loss, imitation_loss, split_pairs_across_heads
from memory.model import MemoryTransformer, build_model
from memory.tokens import (
    action_position,
    batch_expert_matrix,
    expert_matrix,
    obs_position,
    valid_attention_mask,
)

SIZES = dict(d_model=32, n_layers=2, n_heads=2, d_ff=64)


def minigrid_batch(B=3, T=6, num_actions=4, lengths=(6, 4, 2), seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.stack(
        [
            torch.randint(0, 11, (B, T, 7, 7), generator=g),
            torch.randint(0, 6, (B, T, 7, 7), generator=g),
            torch.randint(0, 3, (B, T, 7, 7), generator=g),
        ],
        dim=-1,
    )
    actions = torch.randint(0, num_actions, (B, T), generator=g)
    return obs, actions, torch.tensor(lengths)


def tiny_model(seed=0, kind="minigrid", **kw):
    torch.manual_seed(seed)
    return build_model(kind, num_actions=4, **{**SIZES, **kw})


# ---------------------------------------------------------------- tokens and E


def test_token_positions_interleave():
    assert [obs_position(t) for t in range(3)] == [0, 2, 4]
    assert [action_position(t) for t in range(3)] == [1, 3, 5]
    assert obs_position(torch.tensor([1, 2])).tolist() == [2, 4]


def test_expert_matrix_hand_made():
    # o_2 recalls o_0, o_3 recalls o_1 (the thesis' figure 1)
    E = expert_matrix(torch.tensor([[0, 2], [1, 3]]), 4, self_pairs=False)
    assert E.shape == (8, 8)
    assert sorted(map(tuple, E.nonzero().tolist())) == [(4, 0), (6, 2)]
    E = expert_matrix(torch.tensor([[0, 2]]), 3, self_pairs=True)
    assert sorted(map(tuple, E.nonzero().tolist())) == [(0, 0), (2, 2), (4, 0), (4, 4)]
    # an annotated self-pair is just 1
    E = expert_matrix(torch.tensor([[1, 1]]), 2, self_pairs=True)
    assert E.sum() == 2 and E[2, 2] == 1


def test_batch_expert_matrix_padding():
    pairs = [torch.tensor([[0, 2]]), torch.zeros(0, 2, dtype=torch.long)]
    E = batch_expert_matrix(pairs, torch.tensor([3, 2]), 4, self_pairs=True)
    assert E.shape == (2, 8, 8)
    assert sorted(map(tuple, E[0].nonzero().tolist())) == [(0, 0), (2, 2), (4, 0), (4, 4)]
    assert sorted(map(tuple, E[1].nonzero().tolist())) == [(0, 0), (2, 2)]  # no self-pairs on padding
    assert E[:, 6:].sum() == 0


def test_batch_expert_matrix_accepts_collated_padding():
    pairs = [torch.tensor([[0, 2], [1, 2]]), torch.tensor([[0, 1]])]
    padded = torch.tensor([[[0, 2], [1, 2]], [[0, 1], [-1, -1]]])
    lengths = torch.tensor([3, 2])
    for self_pairs in (False, True):
        expected = batch_expert_matrix(pairs, lengths, 3, self_pairs=self_pairs)
        assert torch.equal(batch_expert_matrix(padded, lengths, 3, self_pairs=self_pairs), expected)
    with pytest.raises(ValueError, match="pair 1 of trajectory 1"):
        batch_expert_matrix(torch.tensor([[[0, 2], [-1, -1]], [[0, 1], [1, 5]]]), lengths, 3, self_pairs=False)
    with pytest.raises(ValueError, match="pair 0 of trajectory 0"):  # half-padded rows are errors, not padding
        batch_expert_matrix(torch.tensor([[[-1, 2]], [[0, 1]]]), lengths, 3, self_pairs=False)


@pytest.mark.parametrize("bad", [[[2, 1]], [[0, 3]], [[-1, 1]]])
def test_expert_matrix_rejects_bad_pairs(bad):
    with pytest.raises(ValueError, match="pair 0 of trajectory 0"):
        expert_matrix(torch.tensor(bad), 3, self_pairs=False)


def test_valid_mask_is_causal_and_unpadded():
    valid = valid_attention_mask(torch.tensor([2, 1]), 2)
    assert valid.shape == (2, 4, 4)
    assert torch.equal(valid[0], torch.ones(4, 4).tril().bool())
    expected = torch.zeros(4, 4, dtype=torch.bool)
    expected[:2, :2] = torch.ones(2, 2).tril().bool()
    assert torch.equal(valid[1], expected)
    obs_rows = valid_attention_mask(torch.tensor([2]), 2, rows="obs")[0]
    assert obs_rows[1].sum() == 0 and obs_rows[3].sum() == 0 and obs_rows[2].sum() == 3


def test_split_pairs_partitions():
    pairs = torch.tensor([[p, q] for q in range(1, 9) for p in range(q)])  # Searing Spotlights: every earlier step
    for mode in ("interleave", "contiguous"):
        shares = split_pairs_across_heads(pairs, 4, mode=mode)
        assert len(shares) == 4
        union = torch.cat(shares)
        assert len(union) == len(pairs)  # disjoint
        assert set(map(tuple, union.tolist())) == set(map(tuple, pairs.tolist()))
        # query 8 has 8 keys: every head gets 2 of them
        assert [int((s[:, 1] == 8).sum()) for s in shares] == [2, 2, 2, 2]
    contiguous = split_pairs_across_heads(pairs, 4, mode="contiguous")
    assert contiguous[0][contiguous[0][:, 1] == 8, 0].tolist() == [0, 1]


def test_split_config_gives_one_target_per_head():
    cfg = AttentionTunerConfig(heads="split", layers=(0,))
    pairs = [torch.tensor([[p, 4] for p in range(4)])]
    E = cfg.expert_targets(pairs, torch.tensor([5]), 5, n_heads=4)
    assert set(E) == {(0, h) for h in range(4)}
    row = obs_position(4)
    keys = [set(E[(0, h)][0, row].nonzero().squeeze(1).tolist()) - {row} for h in range(4)]
    assert keys == [{0}, {2}, {4}, {6}]


# ---------------------------------------------------------------- embedders


def test_embedder_shapes():
    assert MinigridEmbedder(16)(torch.zeros(3, 7, 7, 3, dtype=torch.uint8)).shape == (3, 16)
    cnn = NatureCNN(16)
    assert cnn.fc[0].in_features == 3136
    assert cnn(torch.randint(0, 255, (2, 84, 84, 3), dtype=torch.uint8)).shape == (2, 16)
    half = build_model("nature", num_actions=4, obs_shape=(42, 42, 3), **SIZES).obs_embedder
    assert half.fc[0].in_features == 64  # the three convolutions end on one cell of a 42x42 frame
    assert half(torch.randint(0, 255, (2, 42, 42, 3), dtype=torch.uint8)).shape == (2, 32)
    with pytest.raises(ValueError, match=r"\[N, 42, 42, 3\].*\(2, 84, 84, 3\)"):
        half(torch.zeros(2, 84, 84, 3, dtype=torch.uint8))
    with pytest.raises(ValueError, match="at least 36x36.*frame_size=21"):
        NatureCNN(16, frame_size=21)
    with pytest.raises(ValueError, match=r"minigrid.*\(84, 84, 3\)"):
        build_model("minigrid", num_actions=4, obs_shape=(84, 84, 3), **SIZES)
    emb = ActionEmbedder(5, 8)
    a = torch.tensor([[0, 4]])
    one_hot = torch.tanh(emb.mlp[0](torch.nn.functional.one_hot(a, 5).float()))
    torch.testing.assert_close(emb(a), one_hot)


# ---------------------------------------------------------------- model


def test_padding_is_never_read():
    model = tiny_model().eval()
    obs, actions, lengths = minigrid_batch()
    calls = []
    model.obs_embedder.register_forward_hook(lambda m, i, o: calls.append(i[0].shape[0]))
    ref = model(obs, actions, lengths)
    assert calls == [int(lengths.sum())]  # the embedder ran on real steps only
    obs2, actions2 = obs.clone(), actions.clone()
    for b, n in enumerate(lengths.tolist()):
        obs2[b, n:] = torch.randint_like(obs2[b, n:], 0, 3)
        actions2[b, n:] = 3
    out = model(obs2, actions2, lengths)
    for b, n in enumerate(lengths.tolist()):
        torch.testing.assert_close(out[b, :n], ref[b, :n], rtol=0, atol=1e-6)


def test_prediction_at_o_t_does_not_see_a_t():
    model = tiny_model().eval()
    obs, actions, lengths = minigrid_batch()
    ref = model(obs, actions, lengths)
    actions2 = actions.clone()
    actions2[:, 2] = (actions2[:, 2] + 1) % 4
    out = model(obs, actions2, lengths)
    torch.testing.assert_close(out[:, :3], ref[:, :3], rtol=0, atol=1e-6)
    assert not torch.allclose(out[0, 3:], ref[0, 3:])


@pytest.mark.parametrize("kind", ["minigrid", "nature"])
def test_step_with_cache_matches_forward(kind):
    model = tiny_model(kind=kind).eval()
    B, T = 2, 5
    if kind == "minigrid":
        obs, actions, _ = minigrid_batch(B=B, T=T, lengths=(T, T))
    else:
        obs = torch.randint(0, 255, (B, T, 84, 84, 3), dtype=torch.uint8)
        actions = torch.randint(0, 4, (B, T))
    with torch.no_grad():
        ref = model(obs, actions, torch.full((B,), T))
        cache = model.init_cache(B)
        steps = [model.step(obs[:, 0], cache)]
        for t in range(1, T):
            steps.append(model.step(obs[:, t], cache, prev_action=actions[:, t - 1]))
    torch.testing.assert_close(torch.stack(steps, 1), ref, rtol=1e-5, atol=1e-5)
    assert cache.steps == T and cache.layers[0].length == 2 * T - 1


def test_cache_select_drops_episodes():
    model = tiny_model().eval()
    obs, actions, _ = minigrid_batch(B=3, T=4, lengths=(4, 4, 4))
    with torch.no_grad():
        ref = model(obs[[0, 2]], actions[[0, 2]], torch.tensor([4, 4]))
        cache = model.init_cache(3)
        model.step(obs[:, 0], cache)
        model.step(obs[:, 1], cache, actions[:, 0])
        cache.select(torch.tensor([True, False, True]))
        model.step(obs[[0, 2], 2], cache, actions[[0, 2], 1])
        last = model.step(obs[[0, 2], 3], cache, actions[[0, 2], 2])
    torch.testing.assert_close(last, ref[:, 3], rtol=1e-5, atol=1e-5)


def test_step_checks_prev_action():
    model = tiny_model().eval()
    obs, actions, _ = minigrid_batch(B=1, T=2, lengths=(2,))
    cache = model.init_cache(1)
    with pytest.raises(ValueError, match="prev_action"):
        model.step(obs[:, 0], cache, prev_action=actions[:, 0])
    model.step(obs[:, 0], cache)
    with pytest.raises(ValueError, match="prev_action"):
        model.step(obs[:, 1], cache)


# ---------------------------------------------------------------- capture


def test_capture_leaves_outputs_unchanged():
    model = tiny_model().eval()
    obs, actions, lengths = minigrid_batch()
    ref = model(obs, actions, lengths)
    with AttentionCapture(model, heads="all") as cap:
        out = model(obs, actions, lengths)
    assert torch.equal(out, ref)  # bitwise: captured heads are computed on the side
    assert set(cap.maps) == {(l, h) for l in range(2) for h in range(2)}
    A = cap.maps[(0, 1)]
    assert A.shape == (3, 12, 12)
    assert torch.all(A.triu(1) == 0)
    torch.testing.assert_close(A.sum(-1), torch.ones(3, 12))
    # every layer's output unchanged, not only the logits
    outs = {}
    hooks = [layer.register_forward_hook(lambda m, i, o, l=l: outs.setdefault(l, []).append(o)) for l, layer in
             enumerate(model.layers)]
    model(obs, actions, lengths)
    with AttentionCapture(model, heads=[(1, 0)]):
        model(obs, actions, lengths)
    for h in hooks:
        h.remove()
    for l in outs:
        assert torch.equal(outs[l][0], outs[l][1])
    # the hook is gone after the context: no weights are computed any more
    assert all(not layer.self_attention._attention_hooks for layer in model.layers)


def test_capture_leaves_training_outputs_unchanged():
    model = tiny_model().train()
    obs, actions, lengths = minigrid_batch()
    torch.manual_seed(5)
    ref = model(obs, actions, lengths)
    torch.manual_seed(5)
    with AttentionCapture(model, heads=[(0, 0)]) as cap:
        out = model(obs, actions, lengths)
    assert torch.equal(out, ref)  # same dropout draws: the capture consumes no randomness
    assert cap.maps[(0, 0)].requires_grad


def test_captured_map_is_the_attention_that_was_applied():
    torch.manual_seed(0)
    attn = CausalSelfAttention(8, 2).eval()
    x = torch.randn(2, 5, 8)
    with AttentionCapture(attn, heads="all") as cap:
        y = attn(x)
    q, k, v = attn.in_proj(x).view(2, 5, 3, 2, 4).permute(2, 0, 3, 1, 4)
    heads = torch.stack([cap.maps[(0, h)] for h in range(2)], 1) @ v
    torch.testing.assert_close(attn.out_proj(heads.transpose(1, 2).reshape(2, 5, 8)), y)


def test_capture_rejects_unknown_heads():
    model = tiny_model()
    with pytest.raises(ValueError, match="layer 2"):
        AttentionCapture(model, heads=[(2, 0)])
    with pytest.raises(ValueError, match="head 2"):
        AttentionCapture(model, heads=[(0, 2)])


# ---------------------------------------------------------------- loss


def _losses(model, cfg, obs, actions, lengths, pairs):
    with AttentionCapture(model, heads=cfg.capture_heads(n_layers=model.n_layers, n_heads=model.n_heads)) as cap:
        logits = model(obs, actions, lengths)
    bc = imitation_loss(logits, actions, lengths)
    return bc, cfg.loss(cap.maps, pairs, lengths, n_heads=model.n_heads)


def test_imitation_loss_ignores_padding():
    logits = torch.randn(2, 3, 4)
    actions = torch.tensor([[0, 1, 2], [3, 0, 0]])
    lengths = torch.tensor([3, 1])
    expected = torch.nn.functional.cross_entropy(logits.reshape(-1, 4)[[0, 1, 2, 3]], actions.reshape(-1)[[0, 1, 2, 3]])
    torch.testing.assert_close(imitation_loss(logits, actions, lengths), expected)


def test_lambda_zero_adds_no_gradient():
    obs, actions, lengths = minigrid_batch()
    pairs = [torch.tensor([[0, 5], [1, 3]]), torch.tensor([[0, 3]]), torch.zeros(0, 2, dtype=torch.long)]
    grads = []
    for cfg in (None, AttentionTunerConfig(lam=0.0, heads="all")):
        model = tiny_model().eval()
        if cfg is None:
            loss = imitation_loss(model(obs, actions, lengths), actions, lengths)
        else:
            bc, mem = _losses(model, cfg, obs, actions, lengths, pairs)
            assert mem == 0
            loss = bc + mem
        loss.backward()
        grads.append([p.grad.clone() for p in model.parameters()])
    for a, b in zip(*grads):
        assert torch.equal(a, b)


def test_loss_normalisations_and_annotated_mask():
    A = torch.full((1, 2, 2), 0.5).tril()
    A[0, 0, 0] = 1.0
    E = torch.tensor([[[1.0, 0.0], [1.0, 0.0]]])
    valid = valid_attention_mask(torch.tensor([1]), 1)
    maps = {(0, 0): A}
    # 3 valid entries: log terms 0 (A=1,E=1), ln 2, ln 2
    ln2 = torch.log(torch.tensor(2.0))
    torch.testing.assert_close(attention_tuner_loss(maps, E, valid), 2 * ln2 / 3, atol=1e-5, rtol=0)
    torch.testing.assert_close(
        attention_tuner_loss(maps, E, valid, normalise="square", lengths=torch.tensor([1])), 2 * ln2 / 4,
        atol=1e-5, rtol=0,
    )
    assert attention_tuner_loss(maps, E, valid, annotated=torch.tensor([False])) == 0


def test_memory_loss_pulls_head_towards_expert():
    """A few Adam steps on the memory loss alone raise the captured head's attention on the annotated key."""
    model = tiny_model(seed=1)
    model.train()
    obs, actions, _ = minigrid_batch(B=4, T=6, lengths=(6, 6, 6, 6))
    lengths = torch.full((4,), 6)
    pairs = [torch.tensor([[1, 5]])] * 4  # o_5 recalls o_1
    cfg = AttentionTunerConfig(lam=10.0)
    q, k = obs_position(5), obs_position(1)

    def annotated_attention():
        model.eval()
        with torch.no_grad(), AttentionCapture(model, heads=[(0, 0)]) as cap:
            model(obs, actions, lengths)
        model.train()
        return float(cap.maps[(0, 0)][:, q, k].mean())

    before = annotated_attention()
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    for _ in range(25):
        bc, mem = _losses(model, cfg, obs, actions, lengths, pairs)
        opt.zero_grad()
        (bc + mem).backward()
        opt.step()
    after = annotated_attention()
    assert after > before + 0.2, (before, after)
    assert after > 0.3


def test_training_step_backpropagates_through_maps():
    model = tiny_model()
    obs, actions, lengths = minigrid_batch()
    pairs = [torch.tensor([[0, 5]]), torch.tensor([[0, 3]]), torch.tensor([[0, 1]])]
    _, mem = _losses(model, AttentionTunerConfig(), obs, actions, lengths, pairs)
    mem.backward()
    attn = model.layers[0].self_attention
    assert attn.in_proj.weight.grad.abs().sum() > 0  # q, k projections get the memory gradient
    assert model.layers[1].self_attention.in_proj.weight.grad is None  # nothing above the captured layer


def test_memory_transformer_accepts_any_embedder():
    embed = torch.nn.Sequential(torch.nn.Flatten(), torch.nn.Linear(6, 16))
    model = MemoryTransformer(obs_embedder=embed, num_actions=3, d_model=16, n_layers=1, n_heads=4, d_ff=32)
    out = model(torch.randn(2, 3, 2, 3), torch.zeros(2, 3, dtype=torch.long), torch.tensor([3, 1]))
    assert out.shape == (2, 3, 3)


def test_split_loss_on_four_heads_with_nature_cnn():
    """The thesis' split option on Searing Spotlights: every earlier step, dealt across 4 heads of layer 0."""
    model = tiny_model(kind="nature", n_heads=4)
    B, T = 2, 4
    obs = torch.randint(0, 255, (B, T, 84, 84, 3), dtype=torch.uint8)
    actions = torch.randint(0, 4, (B, T))
    lengths = torch.tensor([4, 3])
    every_earlier = [torch.tensor([[p, q] for q in range(1, n) for p in range(q)]) for n in lengths.tolist()]
    padded = torch.full((B, 6, 2), -1)
    for b, pairs in enumerate(every_earlier):
        padded[b, : len(pairs)] = pairs
    cfg = AttentionTunerConfig(heads="split")
    heads = cfg.capture_heads(n_layers=model.n_layers, n_heads=model.n_heads)
    assert heads == [(0, h) for h in range(4)]
    with AttentionCapture(model, heads=heads) as cap:
        logits = model(obs, actions, lengths)
    from_list = cfg.loss(cap.maps, every_earlier, lengths, n_heads=4)
    from_padded = cfg.loss(cap.maps, padded, lengths, n_heads=4)
    torch.testing.assert_close(from_list, from_padded)
    (imitation_loss(logits, actions, lengths) + from_list).backward()
    assert torch.isfinite(model.layers[0].self_attention.in_proj.weight.grad).all()
