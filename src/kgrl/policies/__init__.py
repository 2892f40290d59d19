"""SB3 policies with the KGRL actor."""

from kgrl.policies.actor_critic import KGRLActorCriticPolicy
from kgrl.policies.core import KGRLHead

__all__ = ["KGRLActorCriticPolicy", "KGRLHead"]
