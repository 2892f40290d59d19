"""Which components may act: the head's mask (set_inner, per-state rows), SAC's acting restriction (the
handover), the weights ``knowledge_weights`` reports, and the explicit type tests of kgrl.policies."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO

from kgrl.algos import InnerPolicySAC
from kgrl.algos.kgrl_ppo import forward_replaced
from kgrl.envs import make_env
from kgrl.knowledge import Knowledge
from kgrl.policies import (
    ContinuousKGRLHead,
    DiscreteKGRLHead,
    KGRLActorCriticPolicy,
    KGRLHead,
    KnowledgeSetMixin,
    make_head,
    policy_knowledge,
)
from kgrl.policies.sac import MEASURE_INNER, MEASURE_KNOWLEDGE, TRAIN, KGRLSACPolicy

A = 4


def _mask(name: str, row: list[int]) -> Knowledge:
    m = th.tensor(row, dtype=th.float32)
    return Knowledge(name, lambda obs: m.expand(obs.shape[0], -1).clone(), kind="mask", n_actions=len(row))


def _damp(obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    torque = (-2.0 * obs[:, 2:3]).clamp(-2.0, 2.0)  # Pendulum: oppose the angular velocity
    return torque, th.full_like(torque, -1.0)


def _push(obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    return th.full_like(obs[:, :1], 1.5), th.full_like(obs[:, :1], -1.0)


def _discrete_head() -> DiscreteKGRLHead:
    th.manual_seed(0)
    knowledge = [_mask("a", [1, 0, 0, 0]), _mask("b", [0, 1, 1, 0])]
    head = make_head(knowledge, gym.spaces.Discrete(A), latent_dim=6, features_dim=6, d_k=4)
    assert isinstance(head, DiscreteKGRLHead)
    return head


def _renormalised(weights: dict[str, th.Tensor], left_out: set[str]) -> dict[str, th.Tensor]:
    """The weights with ``left_out`` at 0 and the others divided by their sum, by hand."""
    rest = sum(w for name, w in weights.items() if name not in left_out)
    return {name: th.zeros_like(w) if name in left_out else w / rest for name, w in weights.items()}


def test_set_inner_false_gives_the_weights_renormalised_over_the_knowledge():
    head, latent = _discrete_head(), th.randn(16, 6)
    full = head.weights(latent)
    head.set_inner(False)
    assert not head.uses_inner and head.may_act().tolist() == [False, True, True]
    without = head.weights(latent)
    for name, w in _renormalised(full, {"inner"}).items():
        th.testing.assert_close(without[name], w)
    # The mixture acts by the same weights: its inner weight is exactly 0.
    dist = head.distribution(latent, latent, th.randn(16, A))
    assert (dist.weights[:, 0] == 0).all()
    th.testing.assert_close(dist.weights, th.stack(list(without.values()), dim=1))
    head.set_inner(True)
    assert head.may_act() is None
    th.testing.assert_close(head.weights(latent)["inner"], full["inner"], rtol=0, atol=0)


def test_per_row_mask_renormalises_each_state_over_its_own_components():
    head, latent = _discrete_head(), th.randn(3, 6)
    full = head.weights(latent)
    rows = th.tensor([[True, True, True], [True, False, True], [False, True, False]])
    dist = head.distribution(latent, latent, th.randn(3, A), may_act=rows)
    for i, row in enumerate(rows.tolist()):
        left_out = {name for name, ok in zip(head.components, row) if not ok}
        expected = _renormalised({n: w[i] for n, w in full.items()}, left_out)
        th.testing.assert_close(dist.weights[i], th.stack(list(expected.values())))
    # With set_inner(False) too, both restrictions hold: the last row keeps only "a".
    head.set_inner(False)
    assert head.may_act(rows=rows).tolist() == [[False, True, True], [False, False, True], [False, True, False]]
    dist = head.distribution(latent, latent, th.randn(3, A), may_act=rows)
    th.testing.assert_close(dist.weights[2], th.tensor([0.0, 1.0, 0.0]))


def test_the_mask_leaves_a_component_out_by_name_whatever_the_set():
    head = _discrete_head()
    head.set_inner(False)
    head.set_knowledge([_mask("c", [0, 0, 0, 1]), *head.knowledge], warn_new=False)
    assert head.may_act().tolist() == [False, True, True, True]
    assert head.may_act(left_out=["a"]).tolist() == [False, True, False, True]
    with pytest.raises(ValueError, match="cannot be empty"):
        head.set_knowledge([])


def test_a_head_is_built_for_its_action_space():
    box = gym.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
    assert isinstance(make_head([], box, latent_dim=4, features_dim=4, d_k=2), ContinuousKGRLHead)
    with pytest.raises(TypeError, match="make_head"):
        KGRLHead([], gym.spaces.Discrete(3), latent_dim=4, features_dim=4, d_k=2)
    with pytest.raises(TypeError, match="make_head"):
        DiscreteKGRLHead([], box, latent_dim=4, features_dim=4, d_k=2)


def test_state_dict_names_of_both_heads_are_the_saved_format():
    discrete = _discrete_head()
    box = gym.spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)
    damp = Knowledge("damp", _damp, "gaussian", action_dim=1)
    continuous = make_head([damp], box, latent_dim=6, features_dim=6, d_k=4)
    assert set(discrete.state_dict()) == {
        "query_net.0.weight", "query_net.0.bias", "inner_key_net.0.weight", "inner_key_net.0.bias",
        "keys.keys.a", "keys.keys.b",
    }  # fmt: skip
    assert {k for k in continuous.state_dict() if k.startswith("keys.")} == {"keys.keys.damp"}


# ---------------------------------------------------------------------------------------- policies


def _ppo() -> PPO:
    env = make_env("MiniGrid-DoorKey-5x5-v0", n_envs=2, seed=0)
    knowledge = ["get_key", "open_door", "go_to_goal"]
    return PPO(KGRLActorCriticPolicy, env, n_steps=16, batch_size=32, seed=0, policy_kwargs=dict(knowledge=knowledge))


def test_ppo_knowledge_weights_are_the_weights_its_mixture_acts_by():
    model = _ppo()
    obs = model.env.reset()
    tensor_obs = model.policy.obs_to_tensor(obs)[0]
    for use_inner in (True, False):
        model.policy.set_inner(use_inner)
        with th.no_grad():
            acting = model.policy.get_distribution(tensor_obs).weights
        weights = model.policy.knowledge_weights(obs)
        assert list(weights) == ["inner", "get_key", "open_door", "go_to_goal"]
        np.testing.assert_array_equal(np.stack(list(weights.values()), axis=1), acting.numpy())
        assert (weights["inner"] == 0).all() != use_inner


def _two_rules() -> list[Knowledge]:
    return [Knowledge("damp", _damp, "gaussian", action_dim=1), Knowledge("push", _push, "gaussian", action_dim=1)]


def _handover_sac(knowledge: list[Knowledge]) -> InnerPolicySAC:
    env = make_env("Pendulum-v1", n_envs=3, seed=0)
    return InnerPolicySAC(
        KGRLSACPolicy,
        env,
        learning_starts=10,
        buffer_size=200,
        seed=0,
        handover_episodes=0.2,
        policy_kwargs=dict(net_arch=[16], knowledge=knowledge, key_query_arch=[8], d_k=4),
    )


def test_handover_episode_kinds_give_each_env_its_components():
    model = _handover_sac(_two_rules())
    model._episode_kinds = np.array([TRAIN, MEASURE_INNER, MEASURE_KNOWLEDGE])
    may_act, greedy = model._episode_acting()
    closed = [[False, True, True], [True, False, False], [False, True, True]]  # training rows: no inner yet
    assert may_act.tolist() == closed and greedy.tolist() == [False, True, True]
    model.handover_open = True
    model._sync_handover()
    may_act, _ = model._episode_acting()
    assert may_act.tolist() == [[True, True, True], [True, False, False], [False, True, True]]


def test_sac_knowledge_weights_are_the_weights_its_actor_acts_by():
    model = _handover_sac(_two_rules())
    actor, obs = model.actor, model.env.reset()
    tensor_obs = model.policy.obs_to_tensor(obs)[0]
    with th.no_grad():
        full = actor.get_distribution(tensor_obs).log_weights.exp()
        actor(tensor_obs)  # the closed handover: the actor acts without the inner policy
        acting = actor.action_dist.log_weights.exp()
    weights = model.policy.knowledge_weights(obs)
    np.testing.assert_array_equal(np.stack(list(weights.values()), axis=1), acting.numpy())
    assert (weights["inner"] == 0).all()
    by_hand = _renormalised(dict(zip(["inner", "damp", "push"], full.unbind(1))), {"inner"})
    np.testing.assert_allclose(
        np.stack(list(weights.values()), axis=1), th.stack(list(by_hand.values()), 1).numpy(), rtol=1e-6, atol=1e-7
    )
    # Measurement rows act by their own components, and greedily.
    model._episode_kinds = np.array([TRAIN, MEASURE_INNER, MEASURE_KNOWLEDGE])
    with th.no_grad(), actor.acting_rows(*model._episode_acting()):
        actions = actor(tensor_obs)
        rows = actor.action_dist.log_weights.exp()
        means = th.tanh(actor.action_dist.means)
    th.testing.assert_close(rows[1], th.tensor([1.0, 0.0, 0.0]))
    th.testing.assert_close(actions[1], means[1, 0])  # the inner policy alone, at its mean
    assert rows[2, 0] == 0 and rows[0, 0] == 0
    # Open, every component acts by the attention's own weights again.
    actor.leave_out_when_acting(())
    np.testing.assert_allclose(model.policy.knowledge_weights(obs)["inner"], full[:, 0].numpy(), rtol=1e-6)


def test_policy_knowledge_and_the_type_tests():
    model = _ppo()
    assert isinstance(model.policy, KnowledgeSetMixin)
    assert [k.name for k in policy_knowledge(model.policy)] == ["get_key", "open_door", "go_to_goal"]
    rl = PPO("MlpPolicy", make_env("Pendulum-v1", seed=0), n_steps=16, batch_size=16)
    assert not isinstance(rl.policy, KnowledgeSetMixin) and policy_knowledge(rl.policy) == []


def test_forward_replaced_puts_the_class_forward_back_even_on_error():
    model = _ppo()
    policy = model.policy
    with pytest.raises(RuntimeError, match="inside"), forward_replaced(policy, lambda *a, **k: "replaced"):
        assert policy(None) == "replaced"
        raise RuntimeError("inside")
    assert "forward" not in vars(policy) and policy.forward.__func__ is KGRLActorCriticPolicy.forward
