"""The discrete KGRL mixture (eq. 3) and the attention over named keys (eq. 1)."""

from __future__ import annotations

import gymnasium as gym
import pytest
import torch as th
from torch.distributions import Categorical

from kgrl.knowledge import Knowledge
from kgrl.nn.attention import KnowledgeKeys, knowledge_name, param_name
from kgrl.nn.distributions import KGRLCategoricalDistribution
from kgrl.policies.core import DiscreteKGRLHead

A = 5


def fixed_probs(name: str, probs: list[float]) -> Knowledge:
    p = th.tensor(probs)
    return Knowledge(name, lambda obs: p.expand(obs.shape[0], -1).clone(), kind="probs", n_actions=len(probs))


def fixed_mask(name: str, mask: list[int]) -> Knowledge:
    m = th.tensor(mask, dtype=th.float32)
    return Knowledge(name, lambda obs: m.expand(obs.shape[0], -1).clone(), kind="mask", n_actions=len(mask))


KNOWLEDGE = [
    fixed_mask("a", [1, 0, 0, 0, 0]),
    fixed_probs("b", [0.0, 0.5, 0.5, 0.0, 0.0]),
    fixed_mask("c", [0, 0, 0, 0, 0]),  # no suggestion: uniform
]


def make_head(knowledge=KNOWLEDGE, **kw) -> DiscreteKGRLHead:
    th.manual_seed(0)
    return DiscreteKGRLHead(knowledge, gym.spaces.Discrete(A), latent_dim=6, features_dim=6, d_k=4, **kw)


def mixture(head: DiscreteKGRLHead, latent: th.Tensor, inner_logits: th.Tensor) -> KGRLCategoricalDistribution:
    return head.distribution(latent, latent, inner_logits)


def test_probabilities_sum_to_one_and_match_eq3():
    head = make_head()
    latent, logits = th.randn(32, 6), th.randn(32, A)
    dist = mixture(head, latent, logits)
    probs = dist.probs
    assert th.allclose(probs.sum(-1), th.ones(32), atol=1e-6)
    w = head.weights(latent)
    expected = w["inner"][:, None] * th.softmax(logits, -1)
    expected = expected + w["a"][:, None] * th.softmax(th.tensor([1.0, 0, 0, 0, 0]), -1)
    expected = expected + w["b"][:, None] * th.tensor([0.0, 0.5, 0.5, 0.0, 0.0])
    expected = expected + w["c"][:, None] * th.full((A,), 1 / A)
    assert th.allclose(probs, expected, atol=1e-6)


def test_one_component_equals_plain_categorical():
    head = make_head(knowledge=[])
    latent, logits = th.randn(64, 6), th.randn(64, A)
    dist = mixture(head, latent, logits)
    plain = Categorical(logits=logits)
    actions = plain.sample()
    assert th.allclose(dist.log_prob(actions), plain.log_prob(actions), atol=1e-6)
    assert th.allclose(dist.entropy(), plain.entropy(), atol=1e-6)
    assert th.equal(dist.mode(), logits.argmax(-1))


def test_entropy_matches_monte_carlo():
    head = make_head()
    latent, logits = th.randn(4, 6), th.randn(4, A)
    dist = mixture(head, latent, logits)
    th.manual_seed(1)
    samples = th.stack([dist.sample() for _ in range(20000)])  # (N, B)
    mc = -dist.log_prob(samples).mean(0)
    assert th.allclose(mc, dist.entropy(), atol=0.03)


def test_gradients_reach_query_inner_key_knowledge_keys_and_inner_policy():
    head = make_head()
    latent = th.randn(16, 6)
    inner_net = th.nn.Linear(6, A)
    dist = mixture(head, latent, inner_net(latent))
    actions = th.randint(0, A, (16,))
    (-(dist.log_prob(actions).mean()) - 0.01 * dist.entropy().mean()).backward()
    grads = {
        "query": head.query_net[0].weight.grad,
        "inner key": head.inner_key_net[0].weight.grad,
        "inner policy": inner_net.weight.grad,
        **{f"key {n}": head.keys.key(n).grad for n in head.names},
    }
    for what, g in grads.items():
        assert g is not None and g.abs().sum() > 0, what


@pytest.mark.parametrize("similarity", ["dot", "cosine"])
@pytest.mark.parametrize("beta", ["one", "norm"])
def test_permuting_the_knowledge_set_keeps_the_probabilities(similarity, beta):
    head = make_head(similarity=similarity, beta=beta)
    latent, logits = th.randn(8, 6), th.randn(8, A)
    before = mixture(head, latent, logits).probs
    weights_before = head.weights(latent)
    head.set_knowledge([KNOWLEDGE[2], KNOWLEDGE[0], KNOWLEDGE[1]], warn_new=False)
    after = mixture(head, latent, logits).probs
    assert th.allclose(before, after, atol=1e-6)
    for name, w in head.weights(latent).items():
        assert th.allclose(w, weights_before[name], atol=1e-6)


def test_beta_norm_scales_masks_by_the_norms():
    latent, _logits = th.randn(8, 6), th.randn(8, A)
    head = make_head(knowledge=[KNOWLEDGE[0]], beta="norm")
    lp = head.discrete_probs(latent, head.query_net(latent))
    beta = head.query_net(latent).norm(dim=-1) * head.keys.matrix(["a"]).norm(dim=-1)
    expected = th.softmax(beta[:, None] * th.tensor([1.0, 0, 0, 0, 0]), -1)
    assert th.allclose(lp[:, 0], expected, atol=1e-5)


def test_temperature_flattens_weights():
    latent = th.randn(8, 6)
    sharp = make_head(temperature=0.1).weights(latent)["inner"]
    flat = make_head(temperature=100.0).weights(latent)
    assert th.allclose(th.stack(list(flat.values())), th.full((4, 8), 0.25), atol=0.02)
    assert not th.allclose(sharp, th.full((8,), 0.25), atol=0.02)


def test_keys_by_name_survive_set_changes():
    keys = KnowledgeKeys(["x.y:z", "b"], d_k=3)
    kept = keys.matrix(["x.y:z"]).detach().clone()
    keys.remove("b")
    keys.add("new")
    assert keys.names == ["x.y:z", "new"]
    assert th.equal(keys.matrix(["x.y:z"]), kept)
    assert knowledge_name(param_name("pkg.mod:fn")) == "pkg.mod:fn"
    with pytest.raises(ValueError, match="similarity"):
        KnowledgeKeys([], 3, similarity="l2")


def test_inner_is_a_reserved_name():
    with pytest.raises(ValueError, match="inner"):
        make_head(knowledge=[fixed_mask("inner", [1, 0, 0, 0, 0])])
