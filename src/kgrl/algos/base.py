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
    _last_obs: Any  # SB3's BaseAlgorithm's

    def __init__(self, *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        # An instance attribute: SB3's save stores the instance's __dict__, where kgrl.load finds it.
        self.__dict__["kgrl_algo"] = type(self).kgrl_algo

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: Any = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> Any:
        # SB3 resets the envs where a run starts anew, or where it has no last observation (a resumed run whose
        # envs could not be saved): then every episode starts again, and a subclass that tracks episodes hears it.
        restart = reset_num_timesteps or self._last_obs is None
        out = super()._setup_learn(  # type: ignore[misc]
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        if restart:
            self._episodes_restarted()
        return out

    def _episodes_restarted(self) -> None:
        """Every env has just started a new episode (SB3 reset them); nothing by default."""


class KnowledgeCloning:
    """What the algorithms that clone a knowledge (``rl+bc``: PPO-BC, A2C-BC, SAC-BC) expose.

    :ivar bc_knowledge: the names of the knowledge cloned, combined in order.
    """

    bc_knowledge: list[str]

    @property
    def cloned_knowledge(self) -> Any:
        """The combined :class:`~kgrl.knowledge.Knowledge` the algorithm clones (what it calls while it trains)."""
        return self._bc  # type: ignore[attr-defined]
