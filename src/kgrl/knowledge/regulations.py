"""Regulations: named functions of the observation that forbid actions outright.

A knowledge (:mod:`kgrl.knowledge.base`) only suggests: the attention may follow it or not. A
:class:`~kgrl.knowledge.base.Regulation` binds. It returns an allowed-action mask ``(B, A)``, 1 allowed and
0 forbidden, and a policy that holds it gives the forbidden actions probability 0 in its final
distribution, after the attention, so that no weight can bring them back (action masking, as in
sb3-contrib's MaskablePPO, but declared and saved with the agent by name). Several regulations compose:
the allowed set is the intersection of theirs.

A regulation is knowledge of kind ``"regulation"``: it is registered by the same decorator
(:func:`~kgrl.knowledge.registry.regulation`), in the same registry, resolved by the same specs
(:func:`~kgrl.knowledge.resolve.get_regulation`), checked by the same 0/1 check as a mask, and a saved
model binds it again by name. Regulations act on discrete actions only. This module composes them.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch as th

from kgrl.errors import RegulationError
from kgrl.knowledge.base import Obs, Regulation
from kgrl.knowledge.registry import list_regulations, regulation
from kgrl.knowledge.resolve import bind_regulation, get_regulation, resolve_regulations

# Older kgrl pickled a regulation as a call of this module's bind_regulation: it resolves from here still.
__all__ = [
    "Regulation",
    "allowed_actions",
    "bind_regulation",
    "get_regulation",
    "list_regulations",
    "regulation",
    "resolve_regulations",
]


def allowed_actions(regulations: Sequence[Regulation], obs: Obs, n_actions: int) -> th.Tensor:
    """The actions every regulation allows, ``(B, A)`` bool: the intersection of their masks.

    :raises RegulationError: where a state has no allowed action left, naming the regulations and the state.
    """
    masks = [r(obs, n_actions).allowed for r in regulations]
    allowed = masks[0]
    for m in masks[1:]:
        allowed = allowed & m
    empty = ~allowed.any(dim=-1)
    if bool(empty.any()):
        i = int(empty.nonzero()[0, 0])
        who = ", ".join(f"'{r.name}' allows {_actions(m[i])}" for r, m in zip(regulations, masks))
        raise RegulationError(
            f"the regulations allow no action in state {i} of the batch ({who}; observation: {_state(obs, i)}); "
            "fix the regulations so that every state leaves at least one action allowed"
        )
    return allowed


def _actions(mask: th.Tensor) -> str:
    allowed = mask.nonzero().flatten().tolist()
    return f"actions {allowed}" if allowed else "no action"


def _state(obs: Obs, i: int) -> str:
    """One state of a batch, shortened for a message."""
    if isinstance(obs, dict):
        return "{" + ", ".join(f"{k}: {_state(v, i)}" for k, v in obs.items()) + "}"
    flat = obs[i].flatten().tolist()
    text = ", ".join(f"{v:g}" for v in flat[:24])
    return f"shape {tuple(obs[i].shape)} [{text}{', ...' if len(flat) > 24 else ''}]"
