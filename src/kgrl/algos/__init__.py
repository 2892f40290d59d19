"""SB3 algorithm subclasses for methods that need an update of their own (SB3 itself unmodified)."""

from kgrl.algos.inner_sac import InnerPolicySAC

__all__ = ["InnerPolicySAC"]
