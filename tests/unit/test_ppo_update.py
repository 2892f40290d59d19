"""PPO's update with torch-ac's semantics (kgrl.algos.ppo_update), pinned against torch-ac's formulas."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

from kgrl.algos import KGRLPPO
from kgrl.algos.ppo_update import TruncationAsTermination, rl_starter_init, value_loss
from kgrl.errors import ConfigError


def test_value_loss_forms_on_numbers_worked_by_hand():
    values = th.tensor([1.0, 0.0, 2.0])
    old = th.tensor([0.5, 0.5, 2.0])
    returns = th.tensor([2.0, 0.0, 1.0])
    # Clipped to old +- 0.2: [0.7, 0.3, 2.0].
    # torch-ac: max((V - R)^2, (Vc - R)^2) = max(1, 1.69), max(0, 0.09), max(1, 1) -> mean (1.69 + 0.09 + 1) / 3.
    assert value_loss(values, old, returns, 0.2, "torch_ac").item() == pytest.approx((1.69 + 0.09 + 1.0) / 3)
    # SB3's: mse(R, Vc) = (1.69 + 0.09 + 1) / 3 here too, but unclipped without a clip: (1 + 0 + 1) / 3.
    assert value_loss(values, old, returns, 0.2, "sb3").item() == pytest.approx((1.69 + 0.09 + 1.0) / 3)
    assert value_loss(values, old, returns, None, "sb3").item() == pytest.approx(2.0 / 3)
    # Where the clipped value is nearer the return, torch-ac keeps the larger, unclipped error; SB3 the clipped.
    v, o, r = th.tensor([3.0]), th.tensor([0.0]), th.tensor([1.0])
    assert value_loss(v, o, r, 0.2, "torch_ac").item() == pytest.approx(4.0)  # max(4, 0.64)
    assert value_loss(v, o, r, 0.2, "sb3").item() == pytest.approx(0.64)
    with pytest.raises(ConfigError, match="value_loss must be one of"):
        value_loss(v, o, r, 0.2, "baselines")


def _torch_ac_step(policy, batch, clip_eps: float, entropy_coef: float, value_loss_coef: float, max_grad_norm: float):
    """torch-ac's PPO minibatch step (torch_ac/algos/ppo.py, recurrence 1), written from its formulas."""
    features = policy.extract_features(batch.observations)
    latent_pi, latent_vf = policy.mlp_extractor(features)
    dist = policy._get_action_dist_from_latent(latent_pi)
    value = policy.value_net(latent_vf).flatten()
    actions = batch.actions.long().flatten()
    entropy = dist.entropy().mean()
    ratio = th.exp(dist.log_prob(actions) - batch.old_log_prob)
    surr1 = ratio * batch.advantages
    surr2 = th.clamp(ratio, 1.0 - clip_eps, 1.0 + clip_eps) * batch.advantages
    policy_loss = -th.min(surr1, surr2).mean()
    value_clipped = batch.old_values + th.clamp(value - batch.old_values, -clip_eps, clip_eps)
    v_loss = th.max((value - batch.returns).pow(2), (value_clipped - batch.returns).pow(2)).mean()
    loss = policy_loss - entropy_coef * entropy + value_loss_coef * v_loss
    policy.optimizer.zero_grad()
    loss.backward()
    th.nn.utils.clip_grad_norm_(policy.parameters(), max_grad_norm)
    policy.optimizer.step()


def test_the_torch_ac_update_on_a_fixed_batch_is_torch_acs_formula():
    # Three epochs on one minibatch (the whole rollout), with a clip small enough to bind once the first step
    # has moved the values: at the first step V = V_old, where every value-loss form agrees.
    kwargs = dict(n_steps=32, batch_size=64, n_epochs=3, learning_rate=1e-2, clip_range=0.02, ent_coef=0.01)
    model = KGRLPPO(
        "MlpPolicy",
        make_vec_env("CartPole-v1", n_envs=2, seed=0),
        seed=0,
        value_loss="torch_ac",
        normalize_advantage=False,
        **kwargs,
    )
    model.learn(64)  # one rollout of 2 x 32 steps, then the update on it
    # Again from the same start and the same rollout, by torch-ac's step on a copy taken before the update.
    again = KGRLPPO("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=0), seed=0, **kwargs)
    again.train = lambda: None  # collect the same rollout, update nothing
    again.learn(64)
    before = copy.deepcopy(again.policy)
    (batch,) = list(again.rollout_buffer.get(64))
    for _ in range(3):
        _torch_ac_step(before, batch, clip_eps=0.02, entropy_coef=0.01, value_loss_coef=0.5, max_grad_norm=0.5)
    for (name, mine), theirs in zip(model.policy.state_dict().items(), before.state_dict().values()):
        th.testing.assert_close(mine, theirs, msg=name)
    # And it moved the parameters: the comparison is not of two unchanged copies.
    assert not th.equal(model.policy.value_net.weight, again.policy.value_net.weight)


def _train_logs(model) -> dict[str, str]:
    """What the last update logged (SB3 writes each value with ``str``): learn's last ``train`` is not dumped yet."""
    return {k: f"{type(v).__name__}:{v}" for k, v in model.logger.name_to_value.items() if k.startswith("train/")}


@pytest.mark.parametrize(
    ("env_id", "extra"),
    [
        ("CartPole-v1", {}),
        ("CartPole-v1", {"clip_range_vf": 0.1, "target_kl": 0.002}),  # the value clip, and SB3's early stop
        ("Pendulum-v1", {}),  # a Gaussian policy: SB3 also logs its std
    ],
)
def test_kgrls_one_update_in_sb3s_form_is_sb3s_ppo_train_bit_for_bit(env_id, extra):
    kwargs = dict(n_steps=32, batch_size=16, n_epochs=3, seed=0, **extra)
    sb3 = PPO("MlpPolicy", make_vec_env(env_id, n_envs=2, seed=0), **kwargs)
    sb3.learn(128)
    ours = KGRLPPO("MlpPolicy", make_vec_env(env_id, n_envs=2, seed=0), **kwargs)
    ours.learn(128)
    assert type(ours).train is not PPO.train  # the update is kgrl's, not SB3's own
    for (name, a), b in zip(sb3.policy.state_dict().items(), ours.policy.state_dict().values()):
        assert th.equal(a, b), name
    assert _train_logs(ours) == _train_logs(sb3)  # the same values, of the same types
    assert sb3._n_updates == ours._n_updates
    if extra:  # the early stop bound: fewer updates than 4 rollouts x 3 epochs, and as many as SB3's
        assert ours._n_updates < 12


def test_rl_starter_init_gives_unit_rows_and_zero_bias_and_leaves_convolutions():
    net = th.nn.Sequential(th.nn.Conv2d(3, 4, 2), th.nn.Flatten(), th.nn.Linear(16, 8), th.nn.Linear(8, 3))
    conv = net[0].weight.detach().clone()
    rl_starter_init(net)
    for layer in (net[2], net[3]):
        th.testing.assert_close(layer.weight.norm(dim=1), th.ones(layer.out_features))
        assert th.count_nonzero(layer.bias) == 0
    assert th.equal(net[0].weight, conv)
    model = KGRLPPO(
        "MlpPolicy", make_vec_env("CartPole-v1", n_envs=1, seed=0), n_steps=16, batch_size=16, init="rl_starter"
    )
    assert model.policy.ortho_init is False
    linear = [m for m in model.policy.modules() if isinstance(m, th.nn.Linear)]
    assert linear and all(th.allclose(m.weight.norm(dim=1), th.ones(m.out_features)) for m in linear)


def test_unknown_ppo_options_are_named():
    env = make_vec_env("CartPole-v1", n_envs=1, seed=0)
    with pytest.raises(ConfigError, match="init must be one of sb3, rl_starter"):
        KGRLPPO("MlpPolicy", env, init="xavier")


class _Constant(gym.Env):
    """Reward 1 at every step; episodes end only by the time limit. (Observations of ones: a fresh value net
    with zero biases values a zero observation at exactly 0, which would hide the bootstrap.)"""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.ones(1, np.float32), {}

    def step(self, action):
        return np.ones(1, np.float32), 1.0, False, False, {}


@pytest.mark.parametrize("bootstrap", [True, False])
def test_a_time_limit_end_is_bootstrapped_as_sb3_or_ended_as_torch_ac(bootstrap):
    env = make_vec_env(lambda: gym.wrappers.TimeLimit(_Constant(), max_episode_steps=5), n_envs=1, seed=0)
    model = KGRLPPO("MlpPolicy", env, n_steps=10, batch_size=10, seed=0, bootstrap_truncated=bootstrap)
    model.train = lambda: None
    model.learn(10)
    rewards = model.rollout_buffer.rewards.flatten()
    ends = [4, 9]  # two episodes of 5 steps, each ended by the time limit
    assert np.all(np.delete(rewards, ends) == 1.0)
    # SB3 adds gamma * V(s_T) at a truncation; torch-ac's mask ends the return there.
    assert np.all(rewards[ends] != 1.0) if bootstrap else np.all(rewards[ends] == 1.0)
    assert isinstance(TruncationAsTermination(env).venv, type(env))
