"""Regulations: forbidden actions at probability 0 in the final mixture, exact log-prob, composition, errors."""

from __future__ import annotations

import math

import gymnasium as gym
import pytest
import torch as th
from torch.nn import functional as F

import kgrl
from kgrl.errors import ConfigError, RegulationError, RegulationNotFoundError
from kgrl.experiments.config import resolve_config
from kgrl.knowledge import Knowledge, get_regulation, list_regulations, register, unbound
from kgrl.knowledge.regulations import Regulation, allowed_actions
from kgrl.policies import DiscreteKGRLHead, make_head

A = 4


def _fixed(name: str, row: list[int]) -> Regulation:
    m = th.tensor(row, dtype=th.bool)
    return Regulation(name, lambda obs: m.expand(obs.shape[0], -1).clone(), n_actions=len(row))


def _head(regulations: list[Regulation], knowledge: list[Knowledge] | None = None) -> DiscreteKGRLHead:
    th.manual_seed(0)
    if knowledge is None:
        m = th.tensor([1.0, 0, 0, 0])
        knowledge = [Knowledge("first", lambda obs: m.expand(obs.shape[0], -1).clone(), kind="mask", n_actions=A)]
    head = make_head(knowledge, gym.spaces.Discrete(A), latent_dim=6, features_dim=6, d_k=4, regulations=regulations)
    assert isinstance(head, DiscreteKGRLHead)
    return head


def test_forbidden_actions_get_probability_zero_and_the_rest_renormalise_by_hand():
    head, latent, logits = _head([_fixed("no_0_or_3", [0, 1, 1, 0])]), th.randn(5, 6), th.randn(5, A)
    free = _head([])
    p = free.distribution(th.zeros(5, 1), latent, logits).probs  # the same parameters, no regulation
    dist = head.distribution(th.zeros(5, 1), latent, logits)
    th.testing.assert_close(dist.unregulated, p)
    expected = th.zeros_like(p)
    expected[:, 1:3] = p[:, 1:3] / p[:, 1:3].sum(dim=1, keepdim=True)
    th.testing.assert_close(dist.probs, expected)
    for action in (1, 2):
        th.testing.assert_close(dist.log_prob(th.full((5,), action)), expected[:, action].log())
    assert (dist.log_prob(th.zeros(5, dtype=th.long)) == -math.inf).all()
    kept = expected[:, 1:3]
    th.testing.assert_close(dist.entropy(), -(kept * kept.log()).sum(dim=1))


def test_the_attention_cannot_override_a_regulation_greedy_sampled_and_in_gradients():
    # The knowledge suggests action 0 only, the regulation forbids it: greedy and sampled actions avoid it.
    head, latent = _head([_fixed("no_0", [0, 1, 1, 1])]), th.randn(64, 6, requires_grad=True)
    logits = th.zeros(64, A)
    logits[:, 0] = 10.0  # the inner policy wants action 0 too
    dist = head.distribution(th.zeros(64, 1), latent, logits)
    assert (dist.unregulated.argmax(dim=1) == 0).all()
    assert (dist.mode() != 0).all()
    assert (th.stack([dist.sample() for _ in range(20)]) != 0).all()
    loss = -(dist.log_prob(dist.sample()) + 0.01 * dist.entropy()).mean()
    loss.backward()
    assert th.isfinite(latent.grad).all()


def test_regulations_compose_by_intersection():
    a, b = _fixed("a", [1, 1, 0, 1]), _fixed("b", [0, 1, 1, 1])
    obs = th.zeros(3, 1)
    assert allowed_actions([a, b], obs, A).tolist() == [[False, True, False, True]] * 3
    head, latent, logits = _head([a, b]), th.randn(3, 6), th.randn(3, A)
    probs = head.distribution(obs, latent, logits).probs
    assert (probs[:, [0, 2]] == 0).all()
    th.testing.assert_close(probs.sum(dim=1), th.ones(3))


def test_a_state_where_nothing_is_allowed_raises_one_error_naming_the_regulations_and_the_state():
    def some(obs):
        allowed = th.ones(obs.shape[0], A, dtype=th.bool)
        allowed[1, 1:] = False  # state 1: only action 0
        return allowed

    head = _head([Regulation("only_0_in_state_1", some), _fixed("never_0", [0, 1, 1, 1])])
    with pytest.raises(RegulationError) as e:
        head.distribution(th.arange(3.0).view(3, 1), th.randn(3, 6), th.randn(3, A))
    message = str(e.value)
    assert "state 1 of the batch" in message and "'only_0_in_state_1' allows actions [0]" in message
    assert "'never_0' allows actions [1, 2, 3]" in message and "[1]" in message  # the observation itself


def test_bad_regulation_outputs_and_spaces_get_clear_errors():
    obs = th.zeros(2, 1)
    with pytest.raises(RegulationError, match=r"shape \(2, 4\)"):
        Regulation("short", lambda o: th.ones(2, 3))(obs, A)
    with pytest.raises(RegulationError, match="outside"):
        Regulation("halves", lambda o: th.full((2, A), 0.5))(obs, A)
    with pytest.raises(RegulationError, match="speaks for 3 actions"):
        _head([_fixed("three", [1, 1, 1])])
    box = gym.spaces.Box(-1.0, 1.0, (2,))
    with pytest.raises(RegulationError, match="Discrete action spaces only"):
        make_head([], box, latent_dim=6, features_dim=6, d_k=4, regulations=[_fixed("x", [1, 1])])


def test_sac_refuses_regulations_with_a_clear_error():
    from stable_baselines3 import SAC

    from kgrl.envs import make_env
    from kgrl.policies.sac import KGRLSACPolicy

    env = make_env("Pendulum-v1", n_envs=1, seed=0)
    with pytest.raises(RegulationError, match="continuous"):
        SAC(KGRLSACPolicy, env, policy_kwargs={"regulations": ["tests.user_knowledge:no_lava_ahead"]})
    env.close()


def test_regulations_by_name_and_module_function():
    @kgrl.regulation("no_forward_test", n_actions=7)
    def no_forward(obs):
        """Never forward."""
        allowed = th.ones(obs.shape[0], 7, dtype=th.bool)
        allowed[:, 2] = False
        return allowed

    assert get_regulation("no_forward_test") is no_forward and no_forward.description == "Never forward."
    user = get_regulation("tests.user_knowledge:no_lava_ahead")
    assert user.name == "tests.user_knowledge:no_lava_ahead"
    with pytest.raises(RegulationNotFoundError, match=r"unknown regulation 'nope'.*@kgrl.regulation"):
        get_regulation("nope")
    with pytest.raises(RegulationNotFoundError, match="has no attribute 'missing'"):
        get_regulation("tests.user_knowledge:missing")


def test_run_config_takes_regulations_for_kgrl_on_discrete_actions_only():
    cfg = resolve_config("MiniGrid-LavaGapS5-v0", "ppo", overrides={"regulations": ["x"]})
    assert cfg.regulations == ["x"]
    with pytest.raises(ConfigError, match="need method kgrl"):
        resolve_config("MiniGrid-LavaGapS5-v0", "ppo", overrides={"regulations": ["x"], "method": "rl"})
    with pytest.raises(ConfigError, match="need method kgrl"):
        resolve_config("Pendulum-v1", "sac", overrides={"regulations": ["x"]})


def test_no_regulation_leaves_the_mixture_untouched():
    head, latent, logits = _head([]), th.randn(4, 6), th.randn(4, A)
    dist = head.distribution(th.zeros(4, 1), latent, logits)
    assert dist.allowed is None
    w = F.softmax(head.attention(latent)[0], dim=-1)
    comps = th.stack([F.softmax(logits, dim=-1), F.softmax(th.tensor([1.0, 0, 0, 0]), 0).expand(4, -1)], dim=1)
    th.testing.assert_close(dist.probs, (w.unsqueeze(-1) * comps).sum(dim=1))


def test_a_regulation_is_knowledge_of_its_own_kind_in_the_one_registry():
    from kgrl.errors import KnowledgeNotFoundError
    from kgrl.knowledge import registry

    @kgrl.regulation("never_toggle_test", n_actions=7)
    def never_toggle(obs):
        allowed = th.ones(obs.shape[0], 7, dtype=th.bool)
        allowed[:, 5] = False
        return allowed

    assert isinstance(never_toggle, Knowledge) and never_toggle.kind == "regulation"
    assert registry.get("never_toggle_test") is never_toggle
    assert never_toggle in list_regulations() and never_toggle not in kgrl.list_knowledge()
    # One name stands for one thing: given to the other flag it is refused, naming the flag to use.
    with pytest.raises(KnowledgeNotFoundError, match=r"'never_toggle_test' is a regulation, not knowledge.*--regul"):
        kgrl.get_knowledge("never_toggle_test")
    with pytest.raises(RegulationNotFoundError, match=r"'get_key' is knowledge \(kind 'mask'\), not a regulation"):
        get_regulation("get_key")
    with pytest.raises(ValueError, match="already registered"):
        kgrl.knowledge("never_toggle_test", kind="mask")(lambda obs: obs)
    with pytest.raises(ValueError, match="kind must be one of"):
        Knowledge("odd", lambda obs: obs, kind="regulation")


def test_a_saved_regulation_binds_by_name_or_to_an_unbound_placeholder():
    import pickle

    from kgrl.knowledge.regulations import bind_regulation

    rule = _fixed("test_pickled_rule", [1, 1, 0, 1])
    register(rule)
    assert pickle.loads(pickle.dumps(rule)) is rule  # pickled as its name, bound again by it
    gone = bind_regulation("test_no_such_rule")
    assert isinstance(gone, Regulation) and not gone.bound and rule.bound
    with pytest.raises(RegulationNotFoundError, match="'test_no_such_rule' of this model is not available"):
        gone(th.zeros(2, 1), A)
    assert not unbound("x", "gone").bound  # knowledge marks itself the same way


def test_the_mask_and_the_regulation_share_one_zero_one_check():
    halves = th.full((2, A), 0.5)
    with pytest.raises(RegulationError, match=r"regulation 'halves' returned a value 0\.5 outside \{0, 1\}"):
        Regulation("halves", lambda o: halves)(th.zeros(2, 1), A)
    from kgrl.errors import KnowledgeOutputError

    with pytest.raises(KnowledgeOutputError, match=r"knowledge 'halves' returned a mask value 0\.5 outside \{0, 1\}"):
        Knowledge("halves", lambda o: halves, kind="mask")(th.zeros(2, 1), A)
    allowed = Regulation("ints", lambda o: th.tensor([[1, 0, 1, 1]] * 2))(th.zeros(2, 1), A).allowed
    assert allowed.dtype == th.bool and allowed.tolist() == [[True, False, True, True]] * 2
