"""Short training runs that must learn (the `expensive` ones; still part of the default run)."""

from __future__ import annotations

import pytest

from kgrl.experiments.config import resolve_config
from kgrl.experiments.runner import train


@pytest.mark.expensive
def test_ppo_kgrl_learns_empty_5x5(tmp_path):
    # Measured here: 0.91 mean return after 20k frames (seed 0); the preset gives 50k.
    cfg = resolve_config("MiniGrid-Empty-5x5-v0", overrides={"timesteps": 30_000, "seed": 0})
    assert cfg.knowledge == ["go_to_goal"]
    _run_dir, result = train(cfg, tmp_path / "run", progress_bar=False)
    assert len(result.returns) == 100
    assert result.mean_return > 0.9, result.summary()
