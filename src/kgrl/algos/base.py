"""What every kgrl algorithm shares: its name in the algorithm table, and the behaviour-cloning defaults.

SB3 saves a model's instance attributes, not its class, so each kgrl subclass of an SB3 algorithm
records its table name (``kgrl_algo``) in the instance: :func:`kgrl.load` reads it back to pick the
class (:data:`kgrl.algos.ALGORITHMS`).
"""

from __future__ import annotations

from typing import Any, ClassVar

# c_BC, the behaviour-cloning coefficient: paper A.1.4 (PPO-BC, every MiniGrid env) and A.2.3 (SAC-BC).
DEFAULT_BC_COEF = 1e-3


class KGRLAlgorithm:
    """Mixin (first in the bases) for kgrl's SB3 algorithm subclasses.

    :cvar kgrl_algo: the class's key in :data:`kgrl.algos.ALGORITHMS`, saved with every model.
    """

    kgrl_algo: ClassVar[str]

    def __init__(self, *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        # An instance attribute: SB3's save stores the instance's __dict__, where kgrl.load finds it.
        self.__dict__["kgrl_algo"] = type(self).kgrl_algo


class KnowledgeCloning:
    """What the algorithms that clone a knowledge (``rl+bc``: PPO-BC, A2C-BC, SAC-BC) expose.

    :ivar bc_knowledge: the names of the knowledge cloned, combined in order.
    """

    bc_knowledge: list[str]

    @property
    def cloned_knowledge(self) -> Any:
        """The combined :class:`~kgrl.knowledge.Knowledge` the algorithm clones (what it calls while it trains)."""
        return self._bc  # type: ignore[attr-defined]
