"""External knowledge: the :class:`Knowledge` type, groups, its registry, validation and combination.

Modules, each importing only those listed before it:

- :mod:`~kgrl.knowledge.base`: :class:`Knowledge`, :class:`Regulation` (knowledge of kind
  ``"regulation"``), :class:`KnowledgeGroup` (knowledge computed together), output validation into one
  typed value per kind, evaluation, and the description of observation spaces;
- :mod:`~kgrl.knowledge.registry`: knowledge and regulations by name, the :func:`knowledge` and
  :func:`regulation` decorators and :func:`knowledge_group`;
- :mod:`~kgrl.knowledge.learned`: exported agents, the ``.kgrl`` artifacts;
- :mod:`~kgrl.knowledge.resolve`: specs (names, ``module:function``, ``.kgrl`` paths, ``a+b`` and
  ``a|b``), for knowledge and regulations alike, and :func:`combine`;
- :mod:`~kgrl.knowledge.quality`: knowledge made worse on purpose (:func:`noisy`, :func:`adversarial`,
  :func:`partial`), with specs of their own (``noisy(get_key,0.25)``);
- :mod:`~kgrl.knowledge.regulations`: regulations composed, the actions all of them allow;
- :mod:`~kgrl.knowledge.minigrid`, :mod:`~kgrl.knowledge.fetch`: the paper's rules, and
  :mod:`~kgrl.knowledge.classic`: a Pendulum-v1 controller; registered when this package is imported, so
  that their names resolve wherever ``kgrl`` is.
"""

from kgrl.knowledge import classic, fetch, minigrid  # noqa: F401  (imported for their registrations)
from kgrl.knowledge.base import (
    AllowedOutput,
    DiscreteOutput,
    GaussianOutput,
    Knowledge,
    KnowledgeGroup,
    MaskOutput,
    Obs,
    ProbsOutput,
    Regulation,
    evaluate_knowledge,
    unbound,
)
from kgrl.knowledge.quality import adversarial, noisy, partial
from kgrl.knowledge.registry import knowledge, knowledge_group, list_knowledge, list_regulations, register, regulation
from kgrl.knowledge.regulations import allowed_actions
from kgrl.knowledge.resolve import combine, get_knowledge, get_regulation, resolve

__all__ = [
    "AllowedOutput",
    "DiscreteOutput",
    "GaussianOutput",
    "Knowledge",
    "KnowledgeGroup",
    "MaskOutput",
    "Obs",
    "ProbsOutput",
    "Regulation",
    "adversarial",
    "allowed_actions",
    "combine",
    "evaluate_knowledge",
    "get_knowledge",
    "get_regulation",
    "knowledge",
    "knowledge_group",
    "list_knowledge",
    "list_regulations",
    "noisy",
    "partial",
    "register",
    "regulation",
    "resolve",
    "unbound",
]
