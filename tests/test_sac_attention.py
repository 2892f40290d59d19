"""SAC-KGRL keeps a rule that solves the task (issue 14): the entropy term must not drive the attention away."""

from __future__ import annotations

import pytest
import torch as th

from kgrl.envs import make_env
from kgrl.evaluation import evaluate
from kgrl.experiments.config import resolve_config
from kgrl.experiments.runner import EVAL_SEED_OFFSET, build_model, env_spec, set_threads
from kgrl.knowledge.base import Knowledge, register

RULE = "push_with_velocity_test"


def _push(obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    mean = th.where(obs[:, 1:2] >= 0, 0.9, -0.9).to(obs.dtype)  # push the way the car moves: about 91 alone
    return mean, th.full_like(mean, -1.0)


def _greedy_return_after(seed: int, steps: int, **over) -> float:
    register(Knowledge(RULE, _push, "gaussian", action_dim=1), overwrite=True)
    cfg = resolve_config(
        env="MountainCarContinuous-v0",
        algo="sac",
        overrides={
            "seed": seed,
            "knowledge": [RULE],
            "algo_kwargs": {
                "gamma": 0.99,
                "tau": 0.01,
                "learning_rate": 7.3e-4,
                "learning_starts": 1000,
                "buffer_size": 20_000,
            },
            "policy_kwargs": {"net_arch": [64, 64]},
            **over,
        },
    )
    set_threads(cfg.threads)
    env = make_env(env_spec(cfg), n_envs=1, seed=seed)
    model = build_model(cfg, env)
    model.learn(steps)
    eval_env = make_env(env_spec(cfg), n_envs=2, seed=seed + EVAL_SEED_OFFSET)
    result = evaluate(model, eval_env, 2, deterministic=True)
    env.close()
    eval_env.close()
    return result.mean_return


@pytest.mark.parametrize("seed", [0, 1])
def test_sac_kgrl_keeps_a_solving_rule_through_the_first_updates(seed):
    # With the paper's gradient (--attention-entropy) the entropy bonus moved the attention off this rule
    # within 1000 updates and the car stayed in the valley (greedy return 0) on every seed measured
    # (BENCHMARKS.md, issue 14). kgrl's default lets Q alone move the attention: the rule, or an inner
    # policy as good, solves the task (about 91 on the seeds measured here; the rule alone scores about 91).
    assert _greedy_return_after(seed, 6000) > 50  # the car leaves the valley; stuck in it, about 0
