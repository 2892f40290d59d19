"""What callers ask of a policy, as types: ``isinstance(policy, HoldsKnowledge)`` instead of probing
attributes. KGRL's policies (:class:`~kgrl.policies.core.KnowledgeSetMixin`) and the baselines'
(BC, A2T, KoGuN) hold knowledge; KGRL's and A2T's also report the weight they give each knowledge."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class HoldsKnowledge(Protocol):
    """A policy that acts with knowledge, named in its set's order."""

    @property
    def knowledge_names(self) -> list[str]: ...


@runtime_checkable
class ReportsWeights(Protocol):
    """A policy that says, per state, how much each knowledge (and its own policy, ``"inner"``) weighs."""

    def knowledge_weights(self, obs: Any) -> dict[str, np.ndarray]: ...
