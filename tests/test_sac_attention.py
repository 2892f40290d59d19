"""SAC-KGRL keeps a rule that solves the task (issue 14): the entropy term must not drive the attention away."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from kgrl.envs import make_env
from kgrl.experiments.config import resolve_config
from kgrl.experiments.runner import build_model, env_spec
from kgrl.knowledge.base import Knowledge, register

RULE = "push_with_velocity_test"


def _push(obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    mean = th.where(obs[:, 1:2] >= 0, 0.9, -0.9).to(obs.dtype)  # push the way the car moves: solves it (~91)
    return mean, th.full_like(mean, -1.0)


def _rule_weight_after_updates(seed: int, steps: int, policy_kwargs: dict) -> tuple[float, float]:
    register(Knowledge(RULE, _push, "gaussian", action_dim=1), overwrite=True)
    cfg = resolve_config(
        env="MountainCarContinuous-v0",
        algo="sac",
        overrides={
            "seed": seed,
            "knowledge": [RULE],
            "threads": 1,
            "algo_kwargs": {"gamma": 0.99, "tau": 0.01, "learning_rate": 7.3e-4, "batch_size": 128,
                            "learning_starts": 500, "buffer_size": 10_000},
            "policy_kwargs": {"net_arch": [64, 64], **policy_kwargs},
        },
    )
    env = make_env(env_spec(cfg), n_envs=1, seed=seed)
    model = build_model(cfg, env)
    model.learn(500)  # random actions only: no update yet
    states = th.as_tensor(model.replay_buffer.observations[:500, 0])
    before = float(np.mean(model.policy.knowledge_weights(states)[RULE]))
    model.learn(steps, reset_num_timesteps=False)
    after = float(np.mean(model.policy.knowledge_weights(states)[RULE]))
    env.close()
    return before, after


@pytest.mark.parametrize("seed", [0, 1])
def test_the_attention_stays_on_a_solving_rule_through_the_first_updates(seed):
    # kgrl's default: the entropy term trains the inner Gaussian only, Q alone trains the attention.
    # With the paper's gradient (attention_entropy=True) the weight fell from ~0.5 to ~0.02 within these
    # 1000 updates on every seed measured (BENCHMARKS.md, issue 14); the margin here is 10x that.
    before, after = _rule_weight_after_updates(seed, 1000, {})
    assert before > 0.3  # the rule starts out followed about as much as the inner policy
    assert after > 0.2, f"attention on the solving rule collapsed: {before:.3f} -> {after:.3f}"
