"""SAC-KGRL keeps a rule that solves the task: the entropy term must not drive the attention away.

The MountainCar test measures the attention itself, so it runs without inner_sac: the SAC preset's handover
would keep the rule acting whatever the attention chose."""

from __future__ import annotations

import pytest
import torch as th

from kgrl.envs import make_env
from kgrl.evaluation import evaluate
from kgrl.experiments.build import EVAL_SEED_OFFSET, build_model, env_spec, set_threads
from kgrl.experiments.config import resolve_config
from kgrl.knowledge.base import Knowledge
from kgrl.knowledge.registry import register
from tests.helpers import learn_until

RULE = "push_with_velocity_test"


def _push(obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    mean = th.where(obs[:, 1:2] >= 0, 0.9, -0.9).to(obs.dtype)  # push the way the car moves: about 91 alone
    return mean, th.full_like(mean, -1.0)


def _steps_to_leave_the_valley(seed: int, budget: int, **over) -> tuple[int | None, list[float]]:
    """Train SAC-KGRL past its first 1000 updates, then until a greedy evaluation leaves the valley
    (return > 50) or ``budget`` steps are spent; the steps it took (None: never) and every score."""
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
            "inner_sac": False,
            **over,
        },
    )
    set_threads(cfg.compute.threads)
    env = make_env(env_spec(cfg), n_envs=1, seed=seed)
    eval_env = make_env(env_spec(cfg), n_envs=2, seed=seed + EVAL_SEED_OFFSET)
    model = build_model(cfg, env)
    # Before any update the rule already outweighs the inner policy on some seeds (greedy return ~91):
    # the claim is about what the updates do, so the evaluations start after the first 1000.
    model.learn(2000)

    def score() -> float:
        eval_env.seed(seed + EVAL_SEED_OFFSET)
        return evaluate(model, eval_env, 2, deterministic=True).mean_return

    try:
        return learn_until(model, score, 50.0, budget=budget, every=1000)
    finally:
        env.close()
        eval_env.close()


@pytest.mark.parametrize("seed", [0, 1])
def test_sac_kgrl_keeps_a_solving_rule_through_the_first_updates(seed):
    # With the paper's gradient (--attention-entropy) the entropy bonus moved the attention off this rule
    # within 1000 updates and the car stayed in the valley (greedy return about 0 at every point to 10k
    # steps, 3 of 3 seeds; docs/results/sac_attention.md). kgrl's default lets Q alone move the attention: the
    # rule, or an inner policy as good, solved the task by 2k-4k steps on every seed measured, so 10k is a
    # wide budget, and one evaluation out of the valley (> 50; stuck in it, about 0) is the claim.
    reached, scores = _steps_to_leave_the_valley(seed, budget=10_000)
    assert reached is not None, f"the car never left the valley after the first updates: {scores}"
