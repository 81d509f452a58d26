"""The bounded key-value cache: never more than K tokens, the full cache's logits when K covers the episode, which
tokens each policy keeps, its config keys, and rollouts with a budget."""

from __future__ import annotations

import pytest
import torch

from memory.cache import CacheBudget
from memory.model import build_model

B, T = 3, 12


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return build_model("minigrid", num_actions=4, d_model=32, n_layers=2, n_heads=2, d_ff=64, max_steps=40).eval()


@pytest.fixture(scope="module")
def episode():
    g = torch.Generator().manual_seed(1)
    return torch.randint(0, 3, (B, T, 7, 7, 3), generator=g), torch.randint(0, 4, (B, T), generator=g)


def _roll(model, episode, budget):
    obs, actions = episode
    cache = model.init_cache(B, max_steps=T, budget=budget)
    seen = []  # the most keys any attention layer saw during a step
    hooks = [layer.self_attention.register_attention_hook([0], lambda m, p: seen.append(p[0].shape[-1]))
             for layer in model.layers]
    logits, lengths = [], []
    with torch.inference_mode():
        for t in range(T):
            logits.append(model.step(obs[:, t], cache, None if t == 0 else actions[:, t - 1]))
            lengths.append(cache.length)
    for h in hooks:
        h.remove()
    return torch.stack(logits), lengths, max(seen), cache


@pytest.mark.parametrize("policy", ["attention", "recency"])
def test_a_budget_that_covers_the_episode_gives_the_full_caches_logits(model, episode, policy):
    full, lengths, _, _ = _roll(model, episode, None)
    for tokens in (2 * T - 1, 2 * T, 64):
        bounded, bounded_lengths, _, cache = _roll(model, episode, CacheBudget(tokens, policy=policy))
        assert torch.equal(bounded, full), tokens
        assert bounded_lengths == lengths
        assert cache.positions[0].tolist() == list(range(2 * T - 1))  # nothing evicted


@pytest.mark.parametrize("budget", [CacheBudget(8), CacheBudget(8, policy="recency"), CacheBudget(5, window=0),
                                    CacheBudget(6, heads="all", score="sum"), CacheBudget(6, score="relative"),
                                    CacheBudget(2)])
def test_the_cache_never_holds_more_than_its_budget(model, episode, budget):
    full, _, _, _ = _roll(model, episode, None)
    bounded, lengths, most_keys, cache = _roll(model, episode, budget)
    assert max(lengths) == budget.tokens and most_keys <= budget.tokens
    assert all(layer.k.shape[2] == budget.tokens for layer in cache.layers)  # storage sized once, to the budget
    assert not torch.equal(bounded, full)  # something was evicted, and it mattered
    newest = cache.positions[:, -budget.window:] if budget.window else cache.positions[:, :0]
    assert torch.equal(newest, torch.arange(2 * T - 1 - budget.window, 2 * T - 1).expand_as(newest))
    if budget.policy == "recency":
        assert cache.positions.tolist() == [list(range(2 * T - 1 - budget.tokens, 2 * T - 1))] * B


def test_attention_eviction_keeps_the_highest_scored_older_tokens_and_the_window():
    budget = CacheBudget(6, window=2)
    scores = torch.tensor([[0.1, 0.9, 0.2, 0.8, 0.3, 0.7, 0.0, 0.0],
                           [0.5, 0.5, 0.5, 0.1, 0.1, 0.1, 0.0, 0.0]])
    keep = budget.keep_index(scores, length=8, keep=4)
    assert keep.tolist() == [[1, 3, 6, 7], [0, 1, 6, 7]]  # ties: the earlier token
    recency = CacheBudget(6, window=2, policy="recency").keep_index(scores, length=8, keep=4)
    assert recency.tolist() == [[4, 5, 6, 7]] * 2


@pytest.mark.parametrize("layer", [0, 1])
def test_the_tuned_head_scores_the_tokens_it_attends_to(model, episode, layer):
    """With one scoring head, a token's score is the largest attention that head gave it (checked against the
    full forward pass's captured attention). The last layer computes only the observation tokens' queries."""
    from memory.attention import AttentionCapture

    obs, actions = episode
    _, _, _, cache = _roll(model, episode, CacheBudget(64, heads=((layer, 1),)))
    with torch.inference_mode(), AttentionCapture(model, heads=[(layer, 1)]) as cap:
        model(obs, actions, torch.full((B,), T))
    # the rolled-out episode has 2T - 1 tokens: the full pass's last action token is not part of it
    probs = cap.maps[(layer, 1)][:, : 2 * T - 1, : 2 * T - 1]
    expected = (probs if layer == 0 else probs[:, 0::2]).amax(dim=1)
    torch.testing.assert_close(cache.scores, expected, rtol=1e-4, atol=1e-5)


def test_the_relative_score_weighs_attention_by_the_keys_each_query_saw(model, episode):
    """``score="relative"``: the largest of attention times the keys the query attended over (query ``i`` of the
    full pass sees ``i + 1``), so the first tokens' large shares of a short cache do not dominate as with max."""
    from memory.attention import AttentionCapture

    obs, actions = episode
    _, _, _, cache = _roll(model, episode, CacheBudget(64, heads=((0, 1),), score="relative"))
    _, _, _, plain = _roll(model, episode, CacheBudget(64, heads=((0, 1),)))
    with torch.inference_mode(), AttentionCapture(model, heads=[(0, 1)]) as cap:
        model(obs, actions, torch.full((B,), T))
    probs = cap.maps[(0, 1)][:, : 2 * T - 1, : 2 * T - 1]
    seen = torch.arange(1, 2 * T)[None, :, None]
    torch.testing.assert_close(cache.scores, (probs * seen).amax(dim=1), rtol=1e-4, atol=1e-5)
    assert plain.scores[:, 0].eq(1).all() and not cache.scores[:, 0].eq(cache.scores.amax(dim=1)).all()


def _demos(episode, pairs):
    from tensordict import TensorDict

    from configs.keys import ACTION, LENGTH, OBS, PAIRS

    obs, actions = episode
    return TensorDict({OBS: obs, ACTION: actions, LENGTH: torch.full((B,), T), PAIRS: pairs}, batch_size=[B])


def test_recall_queries_are_the_mean_query_of_each_head_at_the_recall_steps(model, episode):
    from memory.cache import recall_queries

    pairs = torch.tensor([[[1, 5], [2, 9]], [[0, 7], [-1, -1]], [[4, 4], [-1, -1]]])  # p == q is no recall
    inputs = {}
    handle = model.layers[1].register_forward_pre_hook(lambda m, a: inputs.setdefault("x", a[0]))
    with torch.inference_mode():
        model(episode[0], episode[1], torch.full((B,), T))
    handle.remove()
    att = model.layers[1].self_attention
    with torch.inference_mode():
        q = att.in_proj(inputs["x"])[..., : att.d_model].view(B, 2 * T, att.n_heads, att.d_head)
    expected = torch.stack([q[0, 10, 1], q[0, 18, 1], q[1, 14, 1]]).mean(0)
    got = recall_queries(model, [_demos(episode, pairs)], {1: (1,)})
    assert list(got) == [(1, 1)]
    torch.testing.assert_close(got[(1, 1)], expected)
    none = torch.tensor([[[3, 3]]] * B)
    with pytest.raises(ValueError, match="no memory dependency pair"):
        recall_queries(model, [_demos(episode, none)], {1: (1,)})


def test_the_key_score_is_each_new_tokens_key_against_the_recall_query_and_needs_one(model, episode):
    """``score="key"``: a token's score is fixed when it enters (its key against the head's recall query, over the
    square root of the head width), whatever attends to it later; a budget without queries is refused."""
    obs, actions = episode
    query = torch.randn(16, generator=torch.Generator().manual_seed(3))
    budget = CacheBudget(64, heads=((0, 1),), score="key").with_queries({(0, 1): query})
    assert budget == CacheBudget(64, heads=((0, 1),), score="key").with_queries({(0, 1): query.clone()})
    _, _, _, cache = _roll(model, episode, budget)
    inputs = {}
    handle = model.layers[0].register_forward_pre_hook(lambda m, a: inputs.setdefault("x", a[0]))
    with torch.inference_mode():
        model(obs, actions, torch.full((B,), T))
    handle.remove()
    att = model.layers[0].self_attention
    with torch.inference_mode():
        k = att.in_proj(inputs["x"])[..., att.d_model: 2 * att.d_model].view(B, 2 * T, att.n_heads, att.d_head)
    expected = (k[:, : 2 * T - 1, 1] @ query) / 4
    torch.testing.assert_close(cache.scores, expected, rtol=1e-4, atol=1e-4)
    _, lengths, _, small = _roll(model, episode, CacheBudget(8, heads=((0, 1),), score="key",
                                                                   window=2).with_queries({(0, 1): query}))
    assert max(lengths) == 8
    # the last step made room for 2 tokens among the 2T - 3 cached: the 2-token window and the 4 highest-keyed of
    # all the tokens before it (a fixed score: no token evicted earlier could rank among them now)
    older = small.positions[:, :4]
    for b in range(B):
        ranked = torch.sort(expected[b, : 2 * T - 5], descending=True, stable=True).indices[:4].sort().values
        assert older[b].tolist() == ranked.tolist()
    assert small.positions[:, 4:].tolist() == [list(range(2 * T - 5, 2 * T - 1))] * B
    with pytest.raises(ValueError, match=r"score 'key' needs the recall query.*\(layer 0, head 1\) has none"):
        model.init_cache(1, budget=CacheBudget(8, heads=((0, 1),), score="key"))


def test_memory_evaluate_offers_every_score():
    from experiments.table import CACHE_SCORES
    from memory.cache import POLICIES, SCORES
    from memory.evaluate import POLICY_CHOICES, SCORE_CHOICES

    assert SCORE_CHOICES == SCORES == CACHE_SCORES and POLICY_CHOICES == POLICIES


def test_bad_budgets_name_the_value_and_what_is_accepted(model):
    with pytest.raises(ValueError, match=r"tokens must be an integer >= 2.*got 1"):
        CacheBudget(1)
    with pytest.raises(ValueError, match=r"policy must be one of recency, attention, got 'lru'"):
        CacheBudget(8, policy="lru")
    with pytest.raises(ValueError, match=r"window must be in \[0, tokens - 2 = 6\], got 7"):
        CacheBudget(8, window=7)
    with pytest.raises(ValueError, match=r"\(layer 2, head 0\) is not in a model of 2 layers"):
        model.init_cache(1, budget=CacheBudget(8, heads=((2, 0),)))


def test_config_keys_and_rollouts_with_a_budget():
    from configs.errors import ConfigError
    from memory.config import build_config, cache_budget
    from memory.module import build_policy
    from memory.rollout import eval_seeds, evaluate

    cfg = build_config(task="hallway", method="attention-tuner", preset="smoke",
                       overrides=["eval.cache_tokens=16", "eval.cache_policy=recency", "tuner.head=1",
                                  "model.n_heads=2"])
    assert cache_budget(cfg) == CacheBudget(16, policy="recency", heads=((0, 1),))
    assert cache_budget(build_config(task="hallway", method="vanilla", preset="smoke")) is None
    with pytest.raises(ConfigError, match="'eval.cache_policy': cache policy must be one of recency, attention, got"):
        build_config(task="hallway", method="vanilla", preset="smoke", overrides=["eval.cache_policy=fifo"])
    with pytest.raises(ConfigError, match="'eval.cache_score': cache score 'key' takes its recall queries from the "
                                          "annotated demonstrations, and data.annotated_fraction is 0"):
        build_config(task="hallway", method="attention-tuner", preset="smoke",
                     overrides=["eval.cache_score=key", "data.annotated_fraction=0"])

    torch.manual_seed(0)
    spec = {"kind": "minigrid", "num_actions": 7, "d_model": 16, "n_layers": 1, "n_heads": 2, "d_ff": 32,
            "max_steps": 100}
    model = build_policy(spec).eval()
    kwargs = dict(task="hallway", env_kwargs={"length": 2}, seeds=eval_seeds(3, 8), wave=4, model=model)
    full = evaluate(spec, model.state_dict(), workers=0, **kwargs)
    covering = evaluate(spec, model.state_dict(), workers=0, budget=CacheBudget(200), **kwargs)
    assert covering == full
    small = evaluate(spec, model.state_dict(), workers=0, budget=CacheBudget(4, policy="recency"), **kwargs)
    in_workers = evaluate(spec, model.state_dict(), workers=2, budget=CacheBudget(4, policy="recency"), **kwargs)
    assert small == in_workers and small["trials"] == 8
