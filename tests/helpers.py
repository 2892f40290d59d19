"""Helpers shared by test modules (fixtures live in conftest.py)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


def learn_until(
    model: Any, score: Callable[[], float], threshold: float, *, budget: int, every: int
) -> tuple[int | None, list[float]]:
    """Train ``model`` in chunks of ``every`` frames until ``score() >= threshold`` or ``budget`` is spent.

    Tianshou's ``stop_fn``, for any SB3 algorithm: learning tests claim that a threshold is reached
    within a budget with margin, not one seed's exact outcome (which differs between CPU models).

    :return: the frames trained when the threshold was first reached (None if never), and every score.
    """
    scores: list[float] = []
    while model.num_timesteps < budget:
        model.learn(every, reset_num_timesteps=False)
        scores.append(score())
        if scores[-1] >= threshold:
            return int(model.num_timesteps), scores
    return None, scores
