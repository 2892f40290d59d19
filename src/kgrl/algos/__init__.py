"""SB3 algorithm subclasses for methods that need an update of their own (SB3 itself unmodified)."""

from kgrl.algos.bc import KnowledgeOnly
from kgrl.algos.inner_sac import InnerPolicySAC
from kgrl.algos.kgrl_ppo import KGRLPPO, DictKnowledgeRolloutBuffer, KnowledgeRolloutBuffer
from kgrl.algos.on_policy_bc import A2CBC, PPOBC
from kgrl.algos.sac_bc import SACBC

__all__ = [
    "A2CBC",
    "KGRLPPO",
    "PPOBC",
    "SACBC",
    "DictKnowledgeRolloutBuffer",
    "InnerPolicySAC",
    "KnowledgeOnly",
    "KnowledgeRolloutBuffer",
]
