"""Network parts of the KGRL actor: attention over named keys, mixture distributions, extractors."""

from kgrl.nn.attention import KnowledgeKeys
from kgrl.nn.distributions import KGRLCategoricalDistribution, KGRLSquashedMixtureDistribution
from kgrl.nn.extractors import MiniGridCNN

__all__ = ["KGRLCategoricalDistribution", "KGRLSquashedMixtureDistribution", "KnowledgeKeys", "MiniGridCNN"]
