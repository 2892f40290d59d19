"""Attention over knowledge (paper section 4.1-4.2, eq. 1): one learnable key per knowledge *name*.

The query ``u`` and the inner key ``k_in`` depend on the state; each external key ``k_g`` does not.
Scores are ``u . k`` (the paper) or the cosine of the angle between them, divided by a temperature,
and the weights are their softmax over ``{inner} + knowledge``. Keys live in a ``ParameterDict``
indexed by name, so the set is order-invariant and can gain or lose members (new members get fresh
keys; the others keep theirs).

Which components may act is one boolean mask, inner first, ``(1 + n,)`` or one row per state ``(B, 1 + n)``:
a component that may not act gets the score ``-inf``, so the softmax renormalises the weights over the
others (:func:`mask_scores`).
"""

from __future__ import annotations

from collections.abc import Sequence
from urllib.parse import quote, unquote

import torch as th
from torch import nn
from torch.nn import functional as F

SIMILARITIES = ("dot", "cosine")


def param_name(name: str) -> str:
    """A knowledge name as a ``ParameterDict`` key (which may not contain dots)."""
    return quote(name, safe="").replace(".", "%2E")


def knowledge_name(key: str) -> str:
    """Inverse of :func:`param_name`."""
    return unquote(key)


class KnowledgeKeys(nn.Module):
    """The external knowledge keys, by name, and the attention of a query over them.

    :param names: knowledge names, in any order.
    :param d_k: key dimension (paper: 8 for MiniGrid, 4 for Fetch).
    :param similarity: ``"dot"`` (paper, eq. 1) or ``"cosine"``.
    :param temperature: scores are divided by it before the softmax.
    """

    def __init__(self, names: Sequence[str], d_k: int, similarity: str = "dot", temperature: float = 1.0):
        super().__init__()
        if similarity not in SIMILARITIES:
            raise ValueError(f"similarity must be one of {SIMILARITIES}, got {similarity!r}")
        if temperature <= 0:
            raise ValueError(f"temperature must be > 0, got {temperature}")
        self.d_k = d_k
        self.similarity = similarity
        self.temperature = float(temperature)
        self.keys = nn.ParameterDict()
        # Every forward pass looks the keys up by knowledge name: keep each name's parameter key at hand.
        self._param_names: dict[str, str] = {}
        for name in names:
            self.add(name)

    @property
    def names(self) -> list[str]:
        return [knowledge_name(k) for k in self.keys]

    def key(self, name: str) -> nn.Parameter:
        """The learned key of knowledge ``name``. (``self.keys`` is the ``ParameterDict`` under its escaped
        names; its path, ``keys.keys.<name>`` in a policy's state dict, is part of the saved format.)"""
        return self.keys[self._param_names[name]]

    def add(self, name: str) -> None:
        # nn.Embedding's initialisation, N(0, 1), as the paper's keys (A.1.3, A.2.4)
        device = next((p.device for p in self.keys.values()), None)
        self._param_names[name] = param_name(name)
        self.keys[self._param_names[name]] = nn.Parameter(th.randn(self.d_k, device=device))

    def remove(self, name: str) -> None:
        del self.keys[self._param_names.pop(name)]

    def matrix(self, names: Sequence[str]) -> th.Tensor:
        """Keys of ``names`` stacked as ``(n, d_k)``."""
        if not names:
            return th.zeros(0, self.d_k, device=self._device())
        return th.stack([self.key(n) for n in names])

    def _device(self) -> th.device:
        return next((p.device for p in self.keys.values()), th.device("cpu"))

    def scores(
        self, query: th.Tensor, inner_key: th.Tensor, names: Sequence[str], keys: th.Tensor | None = None
    ) -> th.Tensor:
        """Unnormalised attention ``(B, 1 + n)``: column 0 is the inner policy, then ``names`` in order.

        :param keys: ``matrix(names)`` if the caller has it already.
        """
        keys = self.matrix(names) if keys is None else keys  # (n, d_k)
        if self.similarity == "cosine":
            query = F.normalize(query, dim=-1)
            inner_key = F.normalize(inner_key, dim=-1)
            keys = F.normalize(keys, dim=-1)
        s_in = (query * inner_key).sum(dim=-1, keepdim=True)
        s_g = query @ keys.T
        scores = th.cat([s_in, s_g], dim=-1)
        return scores if self.temperature == 1.0 else scores / self.temperature


def mask_scores(scores: th.Tensor, may_act: th.Tensor | None) -> th.Tensor:
    """``scores`` with ``-inf`` where a component may not act, so that their softmax renormalises over the
    others.

    :param scores: ``(B, 1 + n)`` attention scores, or anything the softmax turns into the weights (the
        log-weights themselves: a softmax is unchanged by a shift of each row).
    :param may_act: boolean, broadcastable to ``scores`` (``(1 + n,)`` or ``(B, 1 + n)``); None: all may act.
    """
    return scores if may_act is None else scores.masked_fill(~may_act, -th.inf)


def restrict_log_weights(log_weights: th.Tensor, may_act: th.Tensor) -> th.Tensor:
    """Log-weights renormalised over the components that may act (:func:`mask_scores` then a log-softmax);
    a row where no component with a weight may act keeps its own log-weights, so that something acts.

    :param log_weights: ``(B, J)`` log-weights (rows log-sum to 0).
    :param may_act: boolean, broadcastable to ``log_weights``.
    """
    out = th.log_softmax(mask_scores(log_weights, may_act), dim=1)
    none_left = ~th.isfinite(out).any(dim=1)
    return th.where(none_left.unsqueeze(1), log_weights, out)
