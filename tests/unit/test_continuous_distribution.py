"""The continuous KGRL mixture (eq. 4): exact density, sampling, gradients, deterministic mode."""

from __future__ import annotations

import itertools

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution

from kgrl.knowledge.base import Knowledge
from kgrl.nn.distributions import KGRLSquashedMixtureDistribution
from kgrl.policies.core import ContinuousKGRLHead

# Three 1-D components (inner first) far enough apart that a wrong weight or tanh correction shows.
LOG_W_1D = th.log_softmax(th.tensor([[0.2, 1.0, -0.5]], dtype=th.float64), dim=1)
MEANS_1D = th.tensor([[[0.3], [-1.2], [1.5]]], dtype=th.float64)
LOG_STDS_1D = th.tensor([[[-0.5], [-1.0], [0.0]]], dtype=th.float64)


def mixture_1d(batch: int = 1) -> KGRLSquashedMixtureDistribution:
    d = KGRLSquashedMixtureDistribution(1)
    return d.proba_distribution(
        LOG_W_1D.expand(batch, -1), MEANS_1D.expand(batch, -1, -1), LOG_STDS_1D.expand(batch, -1, -1)
    )


def one_component(mean: th.Tensor, log_std: th.Tensor) -> KGRLSquashedMixtureDistribution:
    log_w = th.zeros(mean.shape[0], 1, dtype=mean.dtype)  # a single component of weight 1
    return KGRLSquashedMixtureDistribution(mean.shape[1]).proba_distribution(
        log_w, mean.unsqueeze(1), log_std.unsqueeze(1)
    )


def test_one_component_has_the_log_prob_of_sb3_squashed_gaussian():
    gen = th.Generator().manual_seed(0)
    mean, log_std = th.randn(6, 3, generator=gen), th.randn(6, 3, generator=gen) * 0.5 - 0.5
    actions = th.rand(6, 3, generator=gen) * 1.9 - 0.95
    sb3 = SquashedDiagGaussianDistribution(3).proba_distribution(mean, log_std)
    ours = one_component(mean, log_std)
    th.testing.assert_close(ours.log_prob(actions), sb3.log_prob(actions), rtol=1e-5, atol=1e-5)
    # The log-prob of its own sample uses the exact pre-tanh value, as SB3's log_prob_from_params.
    sampled = ours.sample()
    u = ours.gaussian_actions
    th.testing.assert_close(ours.log_prob(sampled, u), sb3.log_prob(sampled, u), rtol=1e-5, atol=1e-5)
    th.testing.assert_close(ours.mode(), sb3.mode())


def test_one_component_samples_like_sb3_squashed_gaussian():
    n = 40_000
    mean = th.tensor([[0.4, -1.0]]).expand(n, -1)
    log_std = th.tensor([[-0.3, 0.2]]).expand(n, -1)
    th.manual_seed(1)
    ours = one_component(mean, log_std).sample()
    th.manual_seed(2)
    sb3 = SquashedDiagGaussianDistribution(2).proba_distribution(mean, log_std).sample()
    # Different random streams (ours also draws the Gumbel choice), so compare the distributions:
    # quantiles of n samples agree to well within 0.02 (their standard error here is < 0.006).
    qs = th.tensor([0.05, 0.25, 0.5, 0.75, 0.95])
    th.testing.assert_close(th.quantile(ours, qs, dim=0), th.quantile(sb3, qs, dim=0), atol=0.02, rtol=0)


def _density_on_grid(n: int = 400_001) -> tuple[np.ndarray, np.ndarray]:
    # Open interval: the density is finite and vanishes at +-1 for these components.
    a = th.linspace(-1.0, 1.0, n, dtype=th.float64)[1:-1]
    p = mixture_1d(len(a)).log_prob(a.unsqueeze(1)).exp()
    return a.numpy(), p.numpy()


def test_mixture_density_integrates_to_one_in_action_space():
    a, p = _density_on_grid()
    assert np.trapezoid(p, a) == pytest.approx(1.0, abs=2e-3)


def test_dropping_the_tanh_correction_would_not_integrate_to_one():
    # Guards the test above: the pre-tanh mixture read as a density over actions is off by far more.
    a, _ = _density_on_grid()
    d = mixture_1d(len(a))
    u = th.atanh(th.as_tensor(a)).unsqueeze(1)
    comp = -0.5 * ((u.unsqueeze(1) - d.means) / d.log_stds.exp()) ** 2 - d.log_stds - 0.5 * np.log(2 * np.pi)
    wrong = th.logsumexp(d.log_weights + comp.sum(-1), dim=1).exp().numpy()
    assert abs(np.trapezoid(wrong, a) - 1.0) > 0.1


def test_mixture_samples_match_the_density_histogram():
    n = 200_000
    th.manual_seed(3)
    samples = mixture_1d(n).sample().squeeze(1).numpy()
    edges = np.linspace(-1.0, 1.0, 41)
    counts, _ = np.histogram(samples, bins=edges)
    a, p = _density_on_grid()
    expected = np.array(
        [np.trapezoid(p[(a >= lo) & (a <= hi)], a[(a >= lo) & (a <= hi)]) for lo, hi in itertools.pairwise(edges)]
    )
    # A bin's frequency has standard error <= sqrt(0.25 / n) ~ 0.0011; allow 4.5 of them.
    np.testing.assert_allclose(counts / n, expected, atol=0.005, rtol=0)


def test_actions_stay_in_bounds_and_log_probs_finite_even_when_saturated():
    th.manual_seed(4)
    log_w = th.log_softmax(th.randn(256, 3), dim=1)
    means = th.randn(256, 3, 2) * 40.0  # far into tanh's flat tails
    log_stds = th.full((256, 3, 2), -1.0)
    d = KGRLSquashedMixtureDistribution(2).proba_distribution(log_w, means, log_stds)
    actions = d.sample()
    assert bool(((actions >= -1) & (actions <= 1)).all())
    assert bool(th.isfinite(d.log_prob(actions)).all())
    assert bool(th.isfinite(d.log_prob(actions.clone())).all())  # re-scored through atanh(clip(a))


def test_deterministic_action_is_tanh_of_the_highest_weight_components_mean():
    log_w = th.log_softmax(th.tensor([[0.0, 2.0, 1.0], [3.0, 0.0, 1.0]]), dim=1)
    means = th.tensor([[[0.1, 0.2], [0.5, -0.7], [2.0, 2.0]], [[-0.3, 0.9], [1.0, 1.0], [0.0, 0.0]]])
    d = KGRLSquashedMixtureDistribution(2).proba_distribution(log_w, means, th.zeros(2, 3, 2))
    first = d.get_actions(deterministic=True)
    th.manual_seed(123)
    again = d.get_actions(deterministic=True)
    th.testing.assert_close(first, again, rtol=0, atol=0)
    th.testing.assert_close(first, th.tanh(th.stack([means[0, 1], means[1, 0]])))


# --------------------------------------------------------------------------------------------------
# Gradients through the head: keys, query and inner key, by log-prob and by the selection itself
# --------------------------------------------------------------------------------------------------
def _toward(obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    mean = (0.5 - obs[:, :2]).clamp(-1, 1)
    return mean, th.full_like(mean, -1.0)


BOX = gym.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)


def _head() -> ContinuousKGRLHead:
    th.manual_seed(5)
    k1 = Knowledge("toward", _toward, "gaussian", action_dim=2)
    k2 = Knowledge("away", lambda o: (-_toward(o)[0], _toward(o)[1]), "gaussian", action_dim=2)
    return ContinuousKGRLHead([k1, k2], BOX, latent_dim=8, features_dim=8, d_k=4, key_query_arch=[16])


def _grads(head: ContinuousKGRLHead) -> dict[str, float]:
    return {
        "keys": sum(float(p.grad.abs().sum()) for p in head.keys.parameters() if p.grad is not None),
        "query": sum(float(p.grad.abs().sum()) for p in head.query_net.parameters() if p.grad is not None),
        "inner_key": sum(float(p.grad.abs().sum()) for p in head.inner_key_net.parameters() if p.grad is not None),
    }


@pytest.mark.parametrize("through", ["log_prob", "selection"])
def test_gradients_reach_knowledge_keys_query_and_inner_key(through: str):
    head = _head()
    obs = th.randn(64, 8)
    inner = th.zeros(64, 2, requires_grad=True)
    d = head.distribution(obs, kq_input=obs, inner=inner, inner_log_std=th.full((64, 2), -0.5))
    actions = d.sample()
    # log_prob: the density's weights depend on the attention. selection: only the straight-through
    # Gumbel-softmax links the sampled action itself to the weights.
    loss = d.log_prob(actions).sum() if through == "log_prob" else (actions * th.tensor([1.0, -2.0])).sum()
    loss.backward()
    for name, g in _grads(head).items():
        assert g > 0, f"no gradient reached the {name} through {through}"


def test_sampled_actions_have_gradient_wrt_log_weights():
    log_w = th.log_softmax(th.tensor([[0.0, 0.5, -0.5]] * 32), dim=1).requires_grad_(True)
    means = th.tensor([[[0.0], [1.0], [-1.0]]] * 32)
    d = KGRLSquashedMixtureDistribution(1).proba_distribution(log_w, means, th.full((32, 3, 1), -2.0))
    d.sample().sum().backward()
    assert log_w.grad is not None and float(log_w.grad.abs().sum()) > 0


def test_each_sample_uses_exactly_one_component():
    # Hard selection: with tiny stds every sample sits next to one component's mean, never between.
    log_w = th.log(th.tensor([[0.5, 0.5]] * 2000))
    means = th.tensor([[[-1.0], [1.0]]] * 2000)
    d = KGRLSquashedMixtureDistribution(1).proba_distribution(log_w, means, th.full((2000, 2, 1), -8.0))
    th.manual_seed(6)
    u = th.atanh(d.sample()).squeeze(1)
    near = ((u + 1).abs() < 1e-2) | ((u - 1).abs() < 1e-2)
    assert bool(near.all())
    assert 0.4 < float((u > 0).float().mean()) < 0.6


# --------------------------------------------------------------------------------------------------
# PPO-KGRL on Box actions (KGRLActorCriticPolicy with the squashed mixture)
# --------------------------------------------------------------------------------------------------
def _damp(obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """Pendulum: torque against the angular velocity (in N m, the env's action units)."""
    mean = (-0.8 * obs[:, 2:3]).clamp(-1.9, 1.9)
    return mean, th.full_like(mean, -1.0)


def test_ppo_kgrl_on_pendulum_with_user_knowledge(tmp_path):
    from stable_baselines3 import PPO

    from kgrl.envs import make_env
    from kgrl.policies.actor_critic import KGRLActorCriticPolicy

    damp = Knowledge("damp", _damp, "gaussian", action_dim=1)
    env = make_env("Pendulum-v1", n_envs=2, seed=0)
    model = PPO(
        KGRLActorCriticPolicy,
        env,
        n_steps=64,
        batch_size=64,
        n_epochs=2,
        seed=0,
        policy_kwargs=dict(knowledge=[damp], d_k=4, key_query_arch=[16]),
    )
    assert model.policy.squash_output  # actions leave the policy in [-1, 1], SB3 rescales them
    before = model.policy.kgrl.keys.key("damp").detach().clone()
    model.learn(256)
    assert not th.equal(model.policy.kgrl.keys.key("damp").detach(), before)  # PPO trained the key
    obs = env.reset()
    actions, _ = model.predict(obs, deterministic=True)
    assert actions.shape == (2, 1) and bool(np.all(np.abs(actions) <= 2.0))
    # The knowledge component, squashed and rescaled as SB3 rescales actions, is the rule's torque.
    with th.no_grad():
        o, _ = model.policy.obs_to_tensor(obs)
        d = model.policy.get_distribution(o)
        torque = model.policy.unscale_action(th.tanh(d.means[:, 1]).numpy())
    np.testing.assert_allclose(torque, _damp(o)[0].numpy(), atol=1e-4)
    # A saved PPO-KGRL Box model loads and acts the same (squash_output survives the round trip).
    model.save(tmp_path / "ppo.zip")
    loaded = PPO.load(tmp_path / "ppo.zip", custom_objects={"policy_kwargs": {**model.policy_kwargs}})
    assert loaded.policy.squash_output
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], actions)


def test_log_prob_of_sample_without_attention_grad_keeps_the_value_and_cuts_the_weights_gradient():
    log_w = LOG_W_1D.expand(64, -1).clone().requires_grad_(True)
    means = MEANS_1D.expand(64, -1, -1).clone().requires_grad_(True)
    d = KGRLSquashedMixtureDistribution(1).proba_distribution(log_w, means, LOG_STDS_1D.expand(64, -1, -1))
    th.manual_seed(0)
    actions = d.sample()
    exact = d.log_prob(actions, d.gaussian_actions)
    full, cut = d.log_prob_of_sample(attention_grad=True), d.log_prob_of_sample(attention_grad=False)
    th.testing.assert_close(full, exact)
    th.testing.assert_close(cut, exact)  # the same number: only the gradient's paths differ
    g_full = th.autograd.grad(full.sum(), [log_w, means], retain_graph=True)
    g_cut = th.autograd.grad(cut.sum(), [log_w, means], retain_graph=True, allow_unused=True)
    assert g_full[0].abs().sum() > 0
    assert g_cut[0] is None or float(g_cut[0].abs().sum()) == 0.0
    assert g_cut[1].abs().sum() > 0  # the components still learn from the entropy term
    # Q's path through the sampled action still reaches the weights (straight-through choice).
    (g_q,) = th.autograd.grad(actions.sum(), [log_w])
    assert g_q.abs().sum() > 0


def test_kgrl_sac_policy_saves_its_attention_entropy_setting(tmp_path):
    from stable_baselines3 import SAC

    from kgrl import load
    from kgrl.policies.sac import KGRLSACPolicy

    def hold(obs):
        return th.zeros(obs.shape[0], 1), th.full((obs.shape[0], 1), -1.0)

    k = Knowledge("hold_still_ae", hold, "gaussian", action_dim=1)
    from kgrl.knowledge.registry import register

    register(k)
    model = SAC(KGRLSACPolicy, "Pendulum-v1", policy_kwargs={"knowledge": [k.name], "attention_entropy": False})
    assert model.actor.attention_entropy is False
    model.save(tmp_path / "m.zip")
    assert load(tmp_path / "m.zip", "sac").actor.attention_entropy is False


def test_inner_log_prob_of_sample_is_sb3s_squashed_gaussian_at_the_inner_draw_and_trains_the_inner_policy_only():
    log_w = LOG_W_1D.expand(64, -1).clone().requires_grad_(True)
    means = MEANS_1D.expand(64, -1, -1).clone().requires_grad_(True)
    log_stds = LOG_STDS_1D.expand(64, -1, -1).clone().requires_grad_(True)
    d = KGRLSquashedMixtureDistribution(1).proba_distribution(log_w, means, log_stds)
    th.manual_seed(0)
    d.sample()
    inner = d.inner_log_prob_of_sample()
    # The inner component's draw, whichever component acted: mean + noise * std of component 0.
    u = d._components[:, 0].detach()
    sb3 = SquashedDiagGaussianDistribution(1).proba_distribution(means[:, 0].detach(), log_stds[:, 0].detach())
    th.testing.assert_close(inner, sb3.log_prob(th.tanh(u), u))
    g_w, g_means, g_log_stds = th.autograd.grad(inner.sum(), [log_w, means, log_stds], allow_unused=True)
    assert g_w is None or float(g_w.abs().sum()) == 0.0  # the attention is not in it
    assert g_means[:, 1:].abs().sum() == 0 and g_log_stds[:, 1:].abs().sum() == 0  # nor the knowledge
    assert g_log_stds[:, 0].abs().sum() > 0  # the inner log-std is what it trains


@pytest.mark.parametrize("knowledge", [[], ["hold_still_eo"]])
def test_entropy_of_inner_gives_sac_the_inner_policys_log_prob_and_is_saved(tmp_path, knowledge):
    from stable_baselines3 import SAC

    from kgrl import load
    from kgrl.knowledge.registry import register
    from kgrl.policies.sac import KGRLSACPolicy

    register(Knowledge("hold_still_eo", lambda o: (th.zeros(o.shape[0], 1), -th.ones(o.shape[0], 1)), "gaussian"))
    model = SAC(KGRLSACPolicy, "Pendulum-v1", policy_kwargs={"knowledge": knowledge, "entropy_of": "inner"}, seed=0)
    obs = th.randn(16, 3)
    th.manual_seed(3)
    _, log_prob = model.actor.action_log_prob(obs)
    dist = model.actor.get_distribution(obs)
    th.manual_seed(3)
    dist.sample()
    th.testing.assert_close(log_prob, dist.inner_entropy_log_prob(-1.0))  # Pendulum: SAC's "auto" target is -1
    if not knowledge:  # the inner policy alone, of weight 1: its entropy is the mixture's
        th.testing.assert_close(log_prob, dist.log_prob_of_sample())
    model.save(tmp_path / "m.zip")
    assert load(tmp_path / "m.zip").actor.entropy_of == "inner"


def test_an_unknown_entropy_of_is_refused_with_the_choices():
    from kgrl.errors import ConfigError
    from kgrl.experiments.config import resolve_config
    from kgrl.policies.sac import KGRLSACPolicy

    with pytest.raises(ConfigError, match="entropy_of must be one of mixture, inner"):
        KGRLSACPolicy(gym.spaces.Box(-1, 1, (3,)), gym.spaces.Box(-1, 1, (1,)), lambda _: 1e-3, entropy_of="inners")
    with pytest.raises(ConfigError, match="entropy_of must be one of mixture, inner"):
        resolve_config(env="Pendulum-v1", algo="sac", overrides={"entropy_of": "both"})


def test_the_inner_entropy_counts_the_inner_policy_by_its_weight_and_each_knowledge_at_the_target():
    d = mixture_1d(batch=256)
    th.manual_seed(0)
    d.sample()
    target = -1.0
    log_prob = d.inner_entropy_log_prob(target)
    w_inner = LOG_W_1D[0, 0].exp()
    # SAC's temperature loss reads log_prob + target: the inner policy's excess over the target, by its weight.
    th.testing.assert_close(log_prob + target, w_inner * (d.inner_log_prob_of_sample() + target))
    # With the inner policy left out of the mixture (weight 0) only the target is left: the temperature
    # loss has no gradient, whatever the knowledge's own spread.
    d.proba_distribution(th.tensor([[-th.inf, 1.0, -0.5]], dtype=th.float64).expand(256, -1), d.means, d.log_stds)
    d.sample()
    th.testing.assert_close(d.inner_entropy_log_prob(target), th.full((256,), -target, dtype=th.float64))
