"""External knowledge: the :class:`Knowledge` type, its registry, validation and combination."""

from kgrl.knowledge.base import (
    Knowledge,
    Obs,
    combine,
    get_knowledge,
    knowledge,
    list_knowledge,
    register,
    resolve,
    unbound,
)

__all__ = [
    "Knowledge",
    "Obs",
    "combine",
    "get_knowledge",
    "knowledge",
    "list_knowledge",
    "register",
    "resolve",
    "unbound",
]
