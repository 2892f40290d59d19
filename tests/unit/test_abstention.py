"""Knowledge that abstains: weight exactly 0 where it has no opinion, exact mixtures, the built-ins' variants."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from torch.nn import functional as F

import kgrl
from kgrl.errors import KnowledgeOutputError
from kgrl.knowledge import Knowledge, get_knowledge
from kgrl.knowledge.registry import isolated
from kgrl.nn.distributions import gaussian_log_prob
from kgrl.policies import ContinuousKGRLHead, DiscreteKGRLHead, make_head

A = 4


def _rows_mask(name: str, rows: list[list[int]], abstain: bool = True) -> Knowledge:
    """A mask knowledge with a fixed row per state (a batch of len(rows))."""
    m = th.tensor(rows, dtype=th.float32)
    return Knowledge(name, lambda obs: m[: obs.shape[0]].clone(), kind="mask", n_actions=A, abstain=abstain)


def _head(knowledge: list[Knowledge]) -> DiscreteKGRLHead:
    th.manual_seed(0)
    head = make_head(knowledge, gym.spaces.Discrete(A), latent_dim=6, features_dim=6, d_k=4)
    assert isinstance(head, DiscreteKGRLHead)
    return head


def test_an_abstaining_mask_has_weight_exactly_zero_and_the_others_renormalise_by_hand():
    # State 0: 'a' suggests, 'b' abstains; state 1: both abstain; state 2: both suggest.
    a = _rows_mask("a", [[1, 0, 0, 0], [0, 0, 0, 0], [0, 1, 0, 0]])
    b = _rows_mask("b", [[0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 1, 1]])
    head, latent, obs = _head([a, b]), th.randn(3, 6), th.zeros(3, 1)
    scores = head.attention(latent)[0]  # the attention alone: nobody abstains there
    w = head.weights(latent, obs=obs)
    assert w["b"][0].item() == 0.0 and w["a"][1].item() == 0.0 and w["b"][1].item() == 0.0
    e = scores.exp()
    th.testing.assert_close(w["inner"][0], e[0, 0] / (e[0, 0] + e[0, 1]))
    th.testing.assert_close(w["a"][0], e[0, 1] / (e[0, 0] + e[0, 1]))
    assert w["inner"][1].item() == 1.0  # all abstain: the inner policy alone
    th.testing.assert_close(th.stack([w[n][2] for n in ("inner", "a", "b")]), F.softmax(scores[2], dim=0))


def test_mixture_log_prob_and_entropy_match_a_hand_computation_where_knowledge_abstains():
    a = _rows_mask("a", [[1, 0, 0, 0], [0, 0, 0, 0]])
    b = _rows_mask("b", [[0, 0, 0, 0], [0, 1, 1, 0]])
    head, latent, obs, logits = _head([a, b]), th.randn(2, 6), th.zeros(2, 1), th.randn(2, A)
    scores = head.attention(latent)[0]
    dist = head.distribution(obs, latent, logits)
    inner = F.softmax(logits, dim=-1)
    soft = lambda row: F.softmax(th.tensor(row, dtype=th.float32), dim=0)  # noqa: E731  (beta = 1, the paper's)
    # State 0: inner and 'a' only; state 1: inner and 'b' only.
    for i, (j, row) in enumerate([(1, [1, 0, 0, 0]), (2, [0, 1, 1, 0])]):
        w = F.softmax(scores[i, [0, j]], dim=0)
        p = w[0] * inner[i] + w[1] * soft(row)
        th.testing.assert_close(dist.probs[i], p)
        for action in range(A):
            th.testing.assert_close(dist.log_prob(th.tensor([action, action]))[i], p[action].log())
        th.testing.assert_close(dist.entropy()[i], -(p * p.log()).sum())
    assert dist.weights[0, 2].item() == 0.0 and dist.weights[1, 1].item() == 0.0


def test_every_knowledge_abstaining_is_the_inner_policy_alone_discrete():
    a, b = _rows_mask("a", [[0] * A] * 5), _rows_mask("b", [[0] * A] * 5)
    head, latent, logits = _head([a, b]), th.randn(5, 6), th.randn(5, A)
    dist = head.distribution(th.zeros(5, 1), latent, logits)
    th.testing.assert_close(dist.probs, F.softmax(logits, dim=-1), rtol=0, atol=0)
    th.testing.assert_close(dist.entropy(), th.distributions.Categorical(logits=logits).entropy())


def test_without_the_inner_policy_a_state_where_all_abstain_keeps_the_papers_semantics():
    a = _rows_mask("a", [[0, 0, 0, 0], [1, 0, 0, 0]])
    head, latent = _head([a]), th.randn(2, 6)
    head.set_inner(False)
    dist = head.distribution(th.zeros(2, 1), latent, th.randn(2, A))
    assert th.isfinite(dist.probs).all()
    th.testing.assert_close(dist.probs[0], th.full((A,), 1.0 / A))  # the mask's uniform, as in the paper
    th.testing.assert_close(dist.probs[1], F.softmax(th.tensor([1.0, 0, 0, 0]), dim=0))


def test_default_knowledge_still_speaks_with_a_zero_row():
    a = _rows_mask("a", [[0, 0, 0, 0]], abstain=False)
    head, latent = _head([a]), th.randn(1, 6)
    w = head.weights(latent, obs=th.zeros(1, 1))
    assert w["a"].item() > 0
    th.testing.assert_close(w["a"], head.weights(latent)["a"], rtol=0, atol=0)


def _view(env_id: str) -> th.Tensor:
    from kgrl.envs import make_env

    env = make_env(env_id, n_envs=1, seed=0)
    obs = th.as_tensor(env.reset())
    env.close()
    return obs


def test_the_builtins_abstaining_variants_say_the_same_and_abstain_where_the_paper_suggests_uniformly(placed):
    obs = _view(placed(objects=[("key", (4, 4), None)]))
    empty = _view(placed(objects=[]))
    for name in ("get_key", "open_door", "go_to_goal"):
        paper, abstaining = get_knowledge(name), get_knowledge(name + "_abstain")
        assert not paper.abstain and abstaining.abstain
        th.testing.assert_close(abstaining(obs, 7).values, paper(obs, 7).values)
        assert paper(empty, 7).speaking().all() and not abstaining(empty, 7).speaking().any()
    assert get_knowledge("get_key_abstain")(obs, 7).speaking().all()


def test_probs_and_gaussian_kinds_mark_abstention_as_documented():
    with isolated():

        @kgrl.knowledge("zero_probs", kind="probs", n_actions=2, abstain=True)
        def zero_probs(obs):
            return th.tensor([[0.0, 0.0], [0.5, 0.5]])

        assert zero_probs(th.zeros(2, 1), 2).speaking().tolist() == [False, True]
        paper = kgrl.knowledge("zero_probs_paper", kind="probs", n_actions=2)(zero_probs.fn)
        with pytest.raises(KnowledgeOutputError, match="summing to 0"):
            paper(th.zeros(2, 1), 2)

        def triple(obs):
            return th.zeros(2, 1), th.zeros(2, 1), th.tensor([True, False])

        g = kgrl.knowledge("g_abstain", kind="gaussian", action_dim=1, abstain=True)(triple)
        assert g(th.zeros(2, 3), 1).speaking().tolist() == [True, False]
        with pytest.raises(KnowledgeOutputError, match="abstain=True"):
            kgrl.knowledge("g_paper", kind="gaussian", action_dim=1)(triple)(th.zeros(2, 3), 1)
        bad = kgrl.knowledge("g_bad", kind="gaussian", action_dim=1, abstain=True)(
            lambda obs: (th.zeros(2, 1), th.zeros(2, 1), th.ones(2))
        )
        with pytest.raises(KnowledgeOutputError, match="bool tensor of shape"):
            bad(th.zeros(2, 3), 1)


def _continuous_head(speak: list[bool]) -> ContinuousKGRLHead:
    said = th.tensor(speak)

    def push(obs):
        return th.full((obs.shape[0], 1), 1.0), th.full((obs.shape[0], 1), -1.0), said[: obs.shape[0]].clone()

    def pull(obs):
        return th.full((obs.shape[0], 1), -1.5), th.full((obs.shape[0], 1), -0.5)

    ks = [
        Knowledge("push", push, "gaussian", action_dim=1, abstain=True),
        Knowledge("pull", pull, "gaussian", action_dim=1),
    ]
    th.manual_seed(0)
    space = gym.spaces.Box(-2.0, 2.0, (1,))
    head = make_head(ks, space, latent_dim=6, features_dim=6, d_k=4)
    assert isinstance(head, ContinuousKGRLHead)
    return head


def test_continuous_mixture_log_prob_is_exact_where_a_knowledge_abstains():
    head, latent = _continuous_head([True, False]), th.randn(2, 6)
    obs, mean, log_std = th.zeros(2, 3), th.randn(2, 1), th.full((2, 1), -0.3)
    scores = head.attention(latent)[0]
    dist = head.distribution(obs, latent, mean, log_std)
    assert dist.log_weights[1, 1].item() == -math.inf and dist.log_weights[0, 1].item() > -math.inf
    actions = th.tensor([[0.3], [-0.6]])
    u = th.atanh(actions)
    comps = [
        (mean, log_std),
        (th.full((2, 1), math.atanh(0.5)), th.full((2, 1), -1.0)),  # 1.0 scaled from [-2, 2] to [-1, 1]
        (th.full((2, 1), math.atanh(-0.75)), th.full((2, 1), -0.5)),
    ]
    for i, present in enumerate([[0, 1, 2], [0, 2]]):
        w = F.softmax(scores[i, present], dim=0)
        density = sum(
            w[k] * gaussian_log_prob(u[i : i + 1], comps[j][0][i : i + 1], comps[j][1][i : i + 1]).exp()
            for k, j in enumerate(present)
        )
        expected = density.log() - th.log(1 - th.tanh(u[i]) ** 2 + 1e-6).sum()
        th.testing.assert_close(dist.log_prob(actions)[i], expected.squeeze(), rtol=1e-5, atol=1e-5)


def test_every_knowledge_abstaining_is_the_inner_policy_alone_continuous():
    head = _continuous_head([False, False])
    head.set_knowledge([head.knowledge[0]], warn_new=False)  # 'push' alone, abstaining everywhere
    latent, mean, log_std = th.randn(2, 6), th.randn(2, 1), th.full((2, 1), -0.3)
    dist = head.distribution(th.zeros(2, 3), latent, mean, log_std)
    actions = th.tensor([[0.3], [-0.6]])
    u = th.atanh(actions)
    inner_alone = gaussian_log_prob(u, mean, log_std) - th.log(1 - th.tanh(u) ** 2 + 1e-6).sum(dim=-1)
    th.testing.assert_close(dist.log_prob(actions), inner_alone)
    assert (dist.mode() == th.tanh(mean)).all()


def test_fetch_abstaining_rules_speak_where_the_papers_would_act():
    grip = th.zeros(2, 3)
    rel = th.tensor([[0.0, 0.0, 0.01], [0.2, 0.0, 0.0]])  # in hand; away from the object
    o = th.cat([grip, grip + rel, rel, th.zeros(2, 16)], dim=1)
    obs = {"observation": o, "desired_goal": th.ones(2, 3), "achieved_goal": th.zeros(2, 3)}
    to_goal, to_object = get_knowledge("move_to_goal_abstain"), get_knowledge("move_to_object_abstain")
    assert to_goal(obs, 4).speaks.tolist() == [True, False]
    assert to_object(obs, 4).speaks.tolist() == [False, True]
    th.testing.assert_close(to_goal(obs, 4).mean, get_knowledge("move_to_goal")(obs, 4).mean)


def test_a_policys_knowledge_weights_show_an_abstaining_knowledge_at_zero():
    from stable_baselines3 import PPO

    from kgrl.envs import make_env
    from kgrl.policies import KGRLActorCriticPolicy

    env = make_env("MiniGrid-Empty-5x5-v0", n_envs=2, seed=0)
    model = PPO(KGRLActorCriticPolicy, env, n_steps=8, policy_kwargs={"knowledge": ["get_key_abstain"]}, seed=0)
    obs = env.reset()  # no key anywhere in Empty: the rule abstains in every state
    w = model.policy.knowledge_weights(obs)
    assert (w["get_key_abstain"] == 0).all() and np.allclose(w["inner"], 1.0)
    env.close()
