"""The inner key: a function of the state (the paper's text) or one learned vector (the authors' SAC-KGRL)."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import pytest
import torch as th

from kgrl.knowledge.base import Knowledge
from kgrl.policies.core import ContinuousKGRLHead


def hold(obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    return th.zeros(obs.shape[0], 1), th.full((obs.shape[0], 1), -1.0)


HOLD = Knowledge("hold_still_ik", hold, "gaussian", action_dim=1)
BOX = gym.spaces.Box(-1.0, 1.0, (1,))


def head(inner_key: str) -> ContinuousKGRLHead:
    th.manual_seed(0)
    return ContinuousKGRLHead([HOLD], BOX, latent_dim=5, features_dim=5, d_k=4, key_query_arch=[8], inner_key=inner_key)


def test_a_constant_inner_key_is_the_same_in_every_state_and_learns() -> None:
    constant, state = head("constant"), head("state")
    x = th.randn(6, 5)
    key = constant.inner_key_net(x)
    assert key.shape == (6, 4) and th.equal(key, key[:1].expand(6, -1))
    assert not th.equal(state.inner_key_net(x)[0], state.inner_key_net(x)[1])
    scores, _ = constant.attention(x)
    scores[:, 0].sum().backward()
    assert constant.inner_key_net.key.grad is not None and constant.inner_key_net.key.grad.abs().sum() > 0
    assert constant.config()["inner_key"] == "constant" and state.config()["inner_key"] == "state"


def test_an_unknown_inner_key_is_refused_with_the_choices() -> None:
    with pytest.raises(ValueError, match=r"inner_key must be one of \('state', 'constant'\), got 'fixed'"):
        head("fixed")


def test_sac_kgrl_saves_and_loads_its_constant_inner_key(tmp_path: Path) -> None:
    from stable_baselines3 import SAC

    from kgrl import load
    from kgrl.knowledge.registry import register
    from kgrl.policies.sac import KGRLSACPolicy

    register(HOLD)
    model = SAC(KGRLSACPolicy, "Pendulum-v1", policy_kwargs={"knowledge": [HOLD.name], "inner_key": "constant"})
    key = model.actor.kgrl.inner_key_net.key.detach().clone()
    model.save(tmp_path / "m.zip")
    loaded = load(tmp_path / "m.zip", "sac")
    assert loaded.actor.kgrl.inner_key == "constant"
    assert th.equal(loaded.actor.kgrl.inner_key_net.key.detach(), key)
    # A model saved without the option (every model before it) has the paper's state-dependent key.
    assert SAC(KGRLSACPolicy, "Pendulum-v1", policy_kwargs={"knowledge": [HOLD.name]}).actor.kgrl.inner_key == "state"
