"""Helpers shared by test modules (fixtures live in conftest.py)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


def learn_until(model: Any, reached: Callable[[], bool], *, budget: int, every: int) -> int | None:
    """Train ``model`` in chunks of ``every`` frames until ``reached()`` holds or ``budget`` is spent.

    Tianshou's ``stop_fn``, for any SB3 algorithm: learning tests claim that a threshold is reached
    within a budget with margin, not one seed's exact outcome (which differs between CPU models).

    :return: the frames trained when ``reached()`` first held, or None if it never did.
    """
    while model.num_timesteps < budget:
        model.learn(every, reset_num_timesteps=False)
        if reached():
            return int(model.num_timesteps)
    return None
