"""Short training runs that must learn (the learning layer: in ``make test``, not in ``make test-fast``).

Torch's CPU kernels differ between processors, so one seed's trajectory on one machine is not its
trajectory on another. These tests therefore claim what holds on any machine: the agent reaches a
return well inside what it reaches everywhere, within a budget several times what it needs (training
stops as soon as it gets there, as Tianshou's ``stop_fn`` does). Seed-specific figures belong in
``benchmarks/`` and ``docs/results/``.
"""

from __future__ import annotations

import pytest

from kgrl.envs import make_env
from kgrl.evaluation import evaluate
from kgrl.experiments.build import EVAL_SEED_OFFSET, build_model
from kgrl.experiments.config import resolve_config
from tests.helpers import learn_until


@pytest.mark.expensive
@pytest.mark.parametrize("seed", [0, 1])
def test_ppo_kgrl_learns_empty_5x5(seed):
    # The shortest path scores 0.955. Measured on one Intel machine (2026-12-14, seeds 0-3, 30 sampled
    # episodes every 4k frames): 0.70-0.93 untrained (the goal is always in view, and the random keys
    # already follow the rule in part), >= 0.92 by 12k-16k frames and 0.95 from 16k-20k on. Another
    # CPU model's seed 0 was at 0.885 at 30k frames. The budget is 5x what any seed needed here.
    cfg = resolve_config("MiniGrid-Empty-5x5-v0", overrides={"seed": seed})
    assert cfg.knowledge == ["go_to_goal"]
    env = make_env(cfg.env, n_envs=cfg.envs.n_envs, seed=seed)
    eval_env = make_env(cfg.env, n_envs=10, seed=seed + EVAL_SEED_OFFSET)
    model = build_model(cfg, env)
    frames, history = learn_until(
        model, lambda: evaluate(model, eval_env, 30, deterministic=False).mean_return, 0.92, budget=100_000, every=4_096
    )
    assert frames is not None, f"mean return never reached 0.92 in 100k frames (seed {seed}): {history}"
