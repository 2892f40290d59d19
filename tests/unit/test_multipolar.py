"""MULTIPOLAR (kgrl.policies.multipolar): the sources' outputs weighted per source and action, plus SB3's head."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from kgrl.envs import make_env
from kgrl.errors import ConfigError
from kgrl.experiments.build import build_model, env_spec
from kgrl.experiments.config import resolve_config
from kgrl.knowledge import Knowledge, register, resolve
from kgrl.loading import load
from kgrl.policies import MultipolarPolicy, policy_knowledge
from kgrl.policies.core import actor_latent

DK5 = "MiniGrid-DoorKey-5x5-v0"
RULES = ["get_key", "open_door", "go_to_goal"]
HALF = "multipolar_test_half_cos"  # Pendulum-v1: torque 0.5 cos(theta); abstains where sin(theta) < 0
DOUBLE = "multipolar_test_double_cos"  # 2 cos(theta)


def model_for(env_id: str, knowledge: list[str], n_envs: int = 2):
    cfg = resolve_config(env_id, "ppo", overrides={"method": "multipolar", "knowledge": knowledge, "n_envs": n_envs})
    cfg.algorithm.algo_kwargs.update(n_steps=32, batch_size=32, n_epochs=2)
    env = make_env(env_spec(cfg), n_envs=n_envs, seed=0)
    return build_model(cfg, env), env


@pytest.fixture(scope="module", autouse=True)
def controllers():
    def half(o):
        return 0.5 * o[:, :1], th.full((len(o), 1), -1.0), o[:, 1] >= 0

    register(Knowledge(HALF, half, "gaussian", action_dim=1, abstain=True), overwrite=True)
    register(
        Knowledge(DOUBLE, lambda o: (2 * o[:, :1], th.full((len(o), 1), -1.0)), "gaussian", action_dim=1),
        overwrite=True,
    )


def test_on_discrete_actions_the_logits_are_the_mean_suggestion_plus_the_head():
    model, env = model_for(DK5, RULES)
    try:
        policy = model.policy
        assert isinstance(policy, MultipolarPolicy) and [k.name for k in policy_knowledge(policy)] == RULES
        assert th.equal(policy.source_weights.data, th.ones(3, 7))  # MULTIPOLAR's start: every source at 1
        obs = th.as_tensor(env.reset())
        with th.no_grad():
            policy.source_weights[1] = 3.0  # one source weighed more, to see the weights act
            suggestions = th.stack([k(obs, 7).values.float() for k in resolve(RULES)], dim=1)
            _, latent = actor_latent(policy, obs)  # the actor's own path (its features may be its own)
            by_hand = th.softmax(
                (th.tensor([1.0, 3.0, 1.0])[None, :, None] * suggestions).mean(1) + policy.action_net(latent), -1
            )
            th.testing.assert_close(policy.get_distribution(obs).distribution.probs, by_hand)
    finally:
        env.close()


def test_on_continuous_actions_the_mean_is_the_weighted_controllers_plus_the_head():
    model, env = model_for("Pendulum-v1", [HALF, DOUBLE])
    try:
        policy = model.policy
        theta = np.linspace(-np.pi, np.pi, 16)
        obs = th.as_tensor(np.stack([np.cos(theta), np.sin(theta), np.zeros(16)], 1).astype(np.float32))
        taken = th.linspace(-2, 2, 16)[:, None]
        with th.no_grad():
            _, log_prob, _ = policy.evaluate_actions(obs, taken)
            _, latent = actor_latent(policy, obs)  # the actor's own path (its features may be its own)
            half = th.where(obs[:, 1:2] >= 0, 0.5 * obs[:, :1], th.zeros(16, 1))  # abstaining: 0
            mean = (half + 2 * obs[:, :1]) / 2 + policy.action_net(latent)
            by_hand = th.distributions.Normal(mean, policy.log_std.exp()).log_prob(taken).sum(1)
        th.testing.assert_close(log_prob, by_hand)
    finally:
        env.close()


def test_the_weights_learn_save_and_load_and_the_set_is_fixed(tmp_path):
    model, env = model_for(DK5, RULES)
    try:
        model.learn(128)
        assert not th.equal(model.policy.source_weights.data, th.ones(3, 7))  # the optimizer moves them
        model.save(tmp_path / "model.zip")
        loaded = load(tmp_path / "model.zip", "ppo")
        assert th.equal(loaded.policy.source_weights, model.policy.source_weights)
        obs = env.reset()
        assert np.array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
        with pytest.raises(ConfigError, match=r"built for its knowledge set .* cannot change after training"):
            loaded.policy.set_knowledge(RULES[:2])
        assert loaded.policy.set_knowledge(RULES) == ([], [])
    finally:
        env.close()


def test_multipolar_is_refused_on_sac_and_without_knowledge_in_one_line():
    with pytest.raises(ConfigError, match=r"--method multipolar is built on PPO or A2C .*; use --algo ppo or a2c"):
        resolve_config("Pendulum-v1", "sac", overrides={"method": "multipolar"}, flags=["method"])
    with pytest.raises(ConfigError, match="method multipolar needs knowledge"):
        resolve_config(DK5, overrides={"method": "multipolar", "knowledge": []})
