"""kgrl: knowledge-grounded reinforcement learning on stable-baselines3.

An agent learns its own policy while attending over external knowledge (rules, controllers, networks,
earlier agents); the knowledge set can change at training and evaluation time, and the attention
weights say at every step which knowledge the agent follows.
"""

from kgrl.knowledge import (
    Knowledge,
    Regulation,
    combine,
    get_knowledge,
    knowledge,
    knowledge_group,
    list_knowledge,
    register,
    regulation,
)
from kgrl.loading import load
from kgrl.policies import KGRLActorCriticPolicy
from kgrl.version import __version__

__all__ = [
    "KGRLActorCriticPolicy",
    "Knowledge",
    "Regulation",
    "__version__",
    "combine",
    "get_knowledge",
    "knowledge",
    "knowledge_group",
    "list_knowledge",
    "load",
    "register",
    "regulation",
]
