"""External knowledge: the :class:`Knowledge` type, groups, its registry, validation and combination.

Modules, each importing only those listed before it:

- :mod:`~kgrl.knowledge.base`: :class:`Knowledge`, :class:`KnowledgeGroup` (knowledge computed
  together), output validation, evaluation, and the description of observation spaces;
- :mod:`~kgrl.knowledge.registry`: knowledge by name, the :func:`knowledge` decorator and
  :func:`knowledge_group`;
- :mod:`~kgrl.knowledge.learned`: exported agents, the ``.kgrl`` artifacts;
- :mod:`~kgrl.knowledge.resolve`: specs (names, ``module:function``, ``.kgrl`` paths, ``a+b`` and
  ``a|b``) and :func:`combine`;
- :mod:`~kgrl.knowledge.regulations`: :class:`Regulation`, functions that forbid actions outright, by name
  as knowledge is;
- :mod:`~kgrl.knowledge.minigrid`, :mod:`~kgrl.knowledge.fetch`: the paper's rules, and
  :mod:`~kgrl.knowledge.classic`: a Pendulum-v1 controller; registered when this package is imported, so
  that their names resolve wherever ``kgrl`` is.
"""

from kgrl.knowledge import classic, fetch, minigrid  # noqa: F401  (imported for their registrations)
from kgrl.knowledge.base import Knowledge, KnowledgeGroup, Obs, evaluate_knowledge, unbound
from kgrl.knowledge.registry import knowledge, knowledge_group, list_knowledge, register
from kgrl.knowledge.regulations import Regulation, get_regulation, list_regulations, regulation
from kgrl.knowledge.resolve import combine, get_knowledge, resolve

__all__ = [
    "Knowledge",
    "KnowledgeGroup",
    "Obs",
    "Regulation",
    "combine",
    "evaluate_knowledge",
    "get_knowledge",
    "get_regulation",
    "knowledge",
    "knowledge_group",
    "list_knowledge",
    "list_regulations",
    "register",
    "regulation",
    "resolve",
    "unbound",
]
