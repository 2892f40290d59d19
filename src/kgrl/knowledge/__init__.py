"""External knowledge: the :class:`Knowledge` type, groups, its registry, validation and combination."""

from kgrl.knowledge.base import (
    Knowledge,
    KnowledgeGroup,
    Obs,
    combine,
    evaluate_knowledge,
    get_knowledge,
    knowledge,
    knowledge_group,
    list_knowledge,
    register,
    resolve,
    unbound,
)

__all__ = [
    "Knowledge",
    "KnowledgeGroup",
    "Obs",
    "combine",
    "evaluate_knowledge",
    "get_knowledge",
    "knowledge",
    "knowledge_group",
    "list_knowledge",
    "register",
    "resolve",
    "unbound",
]
