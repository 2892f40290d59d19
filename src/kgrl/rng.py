"""The random states a training run draws from, saved and restored as plain tensors and numbers.

Checkpoints save them so that a resumed run draws what the uninterrupted one would have; the
evaluation curve puts them back after each evaluation so that evaluating changes nothing in the
training. Tensors and numbers only, so a checkpoint reads them back with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import random
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm


def rng_state(model: BaseAlgorithm | None = None) -> dict[str, Any]:
    """The random states SB3 draws from (torch for actions, numpy's legacy global for replay sampling,
    Python's, and the action space's own generator, which SAC's warm-up samples), as tensors and
    numbers only, for a resumed run to go on with them."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()  # noqa: NPY002
    version, internal, gauss_next = random.getstate()
    state: dict[str, Any] = {
        "torch": th.get_rng_state(),
        "numpy": {"kind": kind, "keys": th.from_numpy(keys.astype(np.int64)), "pos": int(pos)},
        "numpy_gauss": [int(has_gauss), float(cached)],
        "python": {"version": version, "internal": th.tensor(internal, dtype=th.int64), "gauss_next": gauss_next},
    }
    if th.cuda.is_available():
        state["cuda"] = th.cuda.get_rng_state_all()
    space_rng = getattr(getattr(model, "action_space", None), "np_random", None)
    if space_rng is not None:
        state["action_space"] = space_rng.bit_generator.state
    return state


def set_rng_state(state: dict[str, Any], model: BaseAlgorithm | None = None) -> None:
    th.set_rng_state(state["torch"])
    n = state["numpy"]
    has_gauss, cached = state["numpy_gauss"]
    np.random.set_state((n["kind"], n["keys"].numpy().astype(np.uint32), n["pos"], has_gauss, cached))  # noqa: NPY002
    p = state["python"]
    random.setstate((p["version"], tuple(int(x) for x in p["internal"].tolist()), p["gauss_next"]))
    if "cuda" in state and th.cuda.is_available():
        th.cuda.set_rng_state_all(state["cuda"])
    if "action_space" in state and model is not None:
        model.action_space.np_random.bit_generator.state = state["action_space"]
