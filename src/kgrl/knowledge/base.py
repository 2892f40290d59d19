"""External knowledge: named, batched, device-agnostic functions of the observation.

A :class:`Knowledge` is the paper's knowledge mapping ``pi_g : S -> A`` (section 3). Its *name* is its
identity: the policy stores one learnable key per name, a saved model records only names, and on load
the names are bound again to code through the registry or ``module:attribute`` import. No code is
ever pickled.

Kinds of output (``B`` is the batch size, ``A`` the number of discrete actions, ``D`` the action dim):

- ``"mask"``: a suggestion mask ``(B, A)`` with values in {0, 1} (bool, int or float). The policy turns
  it into ``softmax(beta * mask)``; a row of zeros means "no suggestion" and becomes uniform.
- ``"probs"``: a probability vector ``(B, A)``: non-negative, each row summing to 1.
- ``"gaussian"``: a pair ``(mean, log_std)`` for continuous actions, ``mean`` of shape ``(B, D)`` in the
  environment's action units and ``log_std`` broadcastable to ``(B, D)``.

A knowledge declared with ``abstain=True`` may say "no opinion" in a state; the policy then leaves it out
of the attention's softmax there (its weight is 0, the others renormalise). Each kind marks such a row:

- ``"mask"``: a row of zeros (instead of "uniform");
- ``"probs"``: a row of zeros (instead of a distribution);
- ``"gaussian"``: a third output ``speaks``, bool ``(B,)``, False where it abstains:
  ``(mean, log_std, speaks)``. Its mean and log-std there must still be finite; they are not used.

Knowledge computed together is declared together (:func:`kgrl.knowledge.registry.knowledge_group`):
several named knowledge share one :class:`KnowledgeGroup` whose function returns all their outputs, and
a policy holding several members calls that function once per forward pass (:func:`evaluate_knowledge`),
the way MaskablePPO hands its ``action_masks`` down explicitly. Nothing is memoised between calls.

This module depends on torch and :mod:`kgrl.errors` only; naming, registering and resolving knowledge
sit above it (:mod:`kgrl.knowledge.registry`, :mod:`kgrl.knowledge.resolve`).
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable, Sequence
from typing import Any, Union

import torch as th

from kgrl.errors import (
    KgrlError,
    KnowledgeError,
    KnowledgeNotFoundError,
    KnowledgeOutputError,
    KnowledgeSpaceError,
)

Obs = Union[th.Tensor, dict[str, th.Tensor]]
KnowledgeOutput = Union[th.Tensor, tuple[th.Tensor, th.Tensor]]

DISCRETE_KINDS = ("mask", "probs")
CONTINUOUS_KINDS = ("gaussian",)
KINDS = DISCRETE_KINDS + CONTINUOUS_KINDS
# Rows of a probability output must sum to one within this tolerance (float32 rounding).
_PROB_ATOL = 1e-4
# torch.allclose's default relative tolerance; against a target of 1 it adds to the absolute one.
_PROB_RTOL = 1e-5


# Spaces are read by their attributes (``spaces``, ``shape``, ``n``, ``nvec``, ``dtype``), as Gymnasium's
# define them, so that this module needs no Gymnasium import.
def space_layout(space: Any) -> Any:
    """A space's type, shape(s) and dtype, as messages show them and :meth:`Knowledge.check_observation_space`
    compares them.

    :return: for a ``Dict`` space, a dict of its entries' layouts; otherwise a string such as
        ``"Box(3, 7, 7) uint8"`` or ``"Discrete(7,) int64"`` (a ``Discrete`` space's shape is its ``n``,
        a ``MultiDiscrete``'s its ``nvec``).
    """
    if hasattr(space, "spaces") and isinstance(space.spaces, dict):
        return {k: space_layout(v) for k, v in space.spaces.items()}
    shape = tuple(space.shape) if getattr(space, "shape", None) is not None else ()
    if hasattr(space, "nvec"):
        shape = tuple(int(n) for n in space.nvec)
    elif hasattr(space, "n"):
        shape = (int(space.n),)
    dtype = getattr(space, "dtype", None)
    return f"{type(space).__name__}{shape}" + (f" {dtype}" if dtype is not None else "")


def space_shapes(space: Any) -> dict[str, tuple[int, ...]] | tuple[int, ...] | None:
    """A space's observation shape(s) alone, as a model and an env compare them.

    :return: for a ``Dict`` space, ``{key: shape}`` (an entry without a shape gives ``()``); otherwise the
        space's shape (``()`` for ``Discrete``), or None for a space without one.
    """
    if hasattr(space, "spaces") and isinstance(space.spaces, dict):
        return {k: tuple(v.shape or ()) for k, v in space.spaces.items()}
    return None if space.shape is None else tuple(space.shape)


def batch_size_of(obs: Obs) -> int:
    """Batch size of an observation as the policy receives it (a tensor or a dict of tensors)."""
    if isinstance(obs, dict):
        return int(next(iter(obs.values())).shape[0])
    return int(obs.shape[0])


@dataclasses.dataclass(frozen=True, eq=False)
class Knowledge:
    """One external knowledge mapping.

    :param name: identity of the knowledge; keys, saved models and weights refer to it by this name.
    :param fn: batched function of the observation, as the policy receives it (a tensor, or a dict of
        tensors for dict observations), before any normalisation. It must run on the tensors' device.
    :param kind: ``"mask"``, ``"probs"`` or ``"gaussian"`` (see the module docstring).
    :param n_actions: for discrete kinds, the number of actions it speaks for (None: any).
    :param action_dim: for ``"gaussian"``, the action dimension it speaks for (None: any).
    :param description: one line shown by ``kgrl knowledge list``.
    :param validate: check every output (shape, dtype, finite, range); turn off only for speed once a
        function is trusted.
    :param group: the :class:`KnowledgeGroup` that computes this knowledge together with others (set
        by :func:`kgrl.knowledge.registry.knowledge_group`); ``fn`` then picks this member's output from the group's.
    :param group_index: this member's position in the group's outputs.
    :param recipe: for a :func:`kgrl.knowledge.resolve.combine` result, its mode and its parts' names.
    :param observation_space: the observation space it was made for, where it knows it (an exported
        agent does); a policy with another one refuses it.
    :param carried_keys: knowledge keys by name that come with it (an exported agent's learned keys):
        a new agent's keys for those names start from them.
    :param abstain: whether it may say "no opinion" in a state (see the module docstring for how each
        kind marks it). False keeps the paper's semantics: a mask row of zeros is a uniform suggestion.

    A Knowledge pickles as its name and unpickles through :func:`kgrl.knowledge.resolve.get_knowledge`
    (the registry, ``module:attribute``, a ``.kgrl`` file or a combination's name), so that saved models
    (SB3 pickles ``policy_kwargs``) and worker processes never carry code. That reduction is registered
    with :mod:`copyreg` by :mod:`kgrl.knowledge.resolve`, the module that resolves names, which the
    package imports with this one.
    """

    name: str
    fn: Callable[[Obs], KnowledgeOutput]
    kind: str = "probs"
    n_actions: int | None = None
    action_dim: int | None = None
    description: str = ""
    validate: bool = True
    group: KnowledgeGroup | None = None
    group_index: int = 0
    recipe: tuple[str, tuple[str, ...]] | None = None
    observation_space: Any = None
    carried_keys: dict[str, th.Tensor] | None = None
    abstain: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"a knowledge name must be a non-empty string, got {self.name!r}")
        if self.kind not in KINDS:
            raise ValueError(f"knowledge '{self.name}': kind must be one of {KINDS}, got {self.kind!r}")

    @property
    def is_discrete(self) -> bool:
        return self.kind in DISCRETE_KINDS

    def check_action_space(self, n_actions: int | None = None, action_dim: int | None = None) -> None:
        """Raise :class:`KnowledgeSpaceError` if this knowledge cannot speak for the given action space."""
        if n_actions is not None:
            if not self.is_discrete:
                raise KnowledgeSpaceError(
                    f"knowledge '{self.name}' is continuous ({self.kind}) but the action space is discrete "
                    f"with {n_actions} actions; give it discrete knowledge (kind 'mask' or 'probs')"
                )
            if self.n_actions is not None and self.n_actions != n_actions:
                raise KnowledgeSpaceError(
                    f"knowledge '{self.name}' speaks for {self.n_actions} actions but the environment has "
                    f"{n_actions}; use knowledge written for this environment"
                )
        if action_dim is not None:
            if self.is_discrete:
                raise KnowledgeSpaceError(
                    f"knowledge '{self.name}' is discrete ({self.kind}) but the action space is continuous "
                    f"with {action_dim} dims; give it continuous knowledge (kind 'gaussian')"
                )
            if self.action_dim is not None and self.action_dim != action_dim:
                raise KnowledgeSpaceError(
                    f"knowledge '{self.name}' speaks for {self.action_dim}-dim actions but the environment's "
                    f"are {action_dim}-dim; use knowledge written for this environment"
                )

    def check_observation_space(self, space: Any) -> None:
        """Raise :class:`KnowledgeSpaceError` if this knowledge was made for other observations."""
        if self.observation_space is None or space is None:
            return
        mine, theirs = space_layout(self.observation_space), space_layout(space)
        if mine != theirs:
            raise KnowledgeSpaceError(
                f"knowledge '{self.name}' reads observations {mine}, but this policy's are {theirs}; "
                "use it on an env with the observation layout it was trained on"
            )

    def __call__(self, obs: Obs, size: int | None = None) -> KnowledgeOutput:
        """Evaluate on a batch; ``size`` is the expected action count / dim (checked if given)."""
        if self.group is not None:  # the group names itself and its members
            return self.finish(self.fn(obs), obs, size)
        return self.finish(_call(f"knowledge '{self.name}'", self.fn, obs), obs, size)

    def finish(self, out: Any, obs: Obs, size: int | None = None) -> KnowledgeOutput:
        """Validate a raw output of this knowledge for ``obs`` and return it in canonical form."""
        if self.validate:
            return validate_output(self, out, batch_size_of(obs), size)
        if self.kind == "mask" and not th.is_floating_point(out):
            return out.to(th.get_default_dtype())
        return out

    def __repr__(self) -> str:
        return f"Knowledge({self.name!r}, kind={self.kind!r})"

    # A copy is the same knowledge: its name is its identity, and a policy's keys refer to it by that name.
    def __copy__(self) -> Knowledge:
        return self

    def __deepcopy__(self, memo: dict) -> Knowledge:
        return self


def _call(who: str, fn: Callable[[Obs], Any], obs: Obs) -> Any:
    """``fn(obs)``; an exception of the user's function becomes a :class:`KnowledgeError` naming ``who``."""
    try:
        return fn(obs)
    except KgrlError:
        raise
    except Exception as e:
        raise KnowledgeError(f"{who} raised {type(e).__name__}: {e}; fix the function") from e


def _fail(k: Knowledge, problem: str, expected: str) -> KnowledgeOutputError:
    return KnowledgeOutputError(f"knowledge '{k.name}' returned {problem}; {expected}")


def _check_tensor(k: Knowledge, x: Any, what: str, shape: tuple[int, ...]) -> th.Tensor:
    if not isinstance(x, th.Tensor):
        raise _fail(k, f"{what} of type {type(x).__name__}", f"return a torch.Tensor of shape {shape}")
    if tuple(x.shape) != shape and not (what == "log_std" and _broadcastable(x.shape, shape)):
        raise _fail(k, f"{what} of shape {tuple(x.shape)}", f"expected shape {shape} (batch, actions)")
    return x


def _describe(x: Any) -> str:
    if isinstance(x, th.Tensor):
        return f"dtype {x.dtype} and shape {tuple(x.shape)}"
    return f"type {type(x).__name__}"


def _broadcastable(a: Sequence[int], b: tuple[int, ...]) -> bool:
    try:
        return tuple(th.broadcast_shapes(tuple(a), b)) == b
    except RuntimeError:
        return False


def validate_output(k: Knowledge, out: Any, batch: int, size: int | None) -> KnowledgeOutput:
    """Check one knowledge output and return it in canonical form (float masks).

    Types, shapes and dtypes are checked in Python. Values are checked with one combined reduction and
    a single read of its result (one host sync per call); only when that check fails are the values
    examined one property at a time, to name what is wrong.
    """
    if k.kind == "gaussian":
        if k.abstain and isinstance(out, tuple) and len(out) == 3:
            mean, log_std, speaks = out
            if not isinstance(speaks, th.Tensor) or speaks.dtype != th.bool or tuple(speaks.shape) != (batch,):
                raise _fail(
                    k,
                    f"a 'speaks' of {_describe(speaks)}",
                    f"return a bool tensor of shape ({batch},), False where the knowledge abstains",
                )
            mean, log_std = validate_output(k, (mean, log_std), batch, size)
            return mean, log_std, speaks
        if not (isinstance(out, tuple) and len(out) == 2):
            expected = "(mean, log_std) or (mean, log_std, speaks)" if k.abstain else "(mean, log_std)"
            if isinstance(out, tuple) and len(out) == 3:
                expected += "; declare it with abstain=True to return 'speaks'"
            raise _fail(k, f"a {type(out).__name__}", f"a 'gaussian' knowledge must return {expected}")
        mean, log_std = out
        dim = size if size is not None else (mean.shape[-1] if isinstance(mean, th.Tensor) else 0)
        mean = _check_tensor(k, mean, "mean", (batch, dim))
        log_std = _check_tensor(k, log_std, "log_std", (batch, dim))
        for what, x in (("mean", mean), ("log_std", log_std)):
            if not th.is_floating_point(x):
                raise _fail(k, f"{what} of dtype {x.dtype}", "return floating-point tensors")
        if not bool(th.isfinite(mean).all() & th.isfinite(log_std).all()):
            for what, x in (("mean", mean), ("log_std", log_std)):
                if not bool(th.isfinite(x).all()):
                    raise _fail(k, f"a non-finite {what} (NaN or inf)", "return finite values")
        return mean, log_std

    n = size if size is not None else (out.shape[-1] if isinstance(out, th.Tensor) and out.ndim else 0)
    out = _check_tensor(k, out, "output", (batch, n))
    if k.kind == "mask":
        if out.dtype == th.bool:  # in {0, 1} by construction: nothing to check
            return out.to(th.get_default_dtype())
        if out.is_complex():
            raise _fail(k, f"a mask of dtype {out.dtype}", "return bool, int or float values in {0, 1}")
        if not bool(((out == 0) | (out == 1)).all()):
            bad = out[(out != 0) & (out != 1)].flatten()[0].item()
            raise _fail(k, f"a mask value {bad}", "a 'mask' knowledge must return values in {0, 1}")
        return out if th.is_floating_point(out) else out.to(th.get_default_dtype())
    # probs
    if not th.is_floating_point(out):
        raise _fail(k, f"probabilities of dtype {out.dtype}", "return a floating-point tensor")
    sums = out.sum(dim=-1)
    # NaN fails every comparison, so this is False for non-finite values too (inf sums to inf or NaN).
    close = (sums - 1).abs() <= _PROB_ATOL + _PROB_RTOL
    if k.abstain:  # a row of zeros is an abstention
        close = close | (sums == 0)
    ok = (out >= 0).all() & close.all()
    if not bool(ok):
        if not bool(th.isfinite(out).all()):
            raise _fail(k, "non-finite probabilities (NaN or inf)", "return finite values")
        if bool((out < 0).any()):
            raise _fail(k, f"a negative probability {out.min().item():.4g}", "probabilities must be >= 0")
        worst = sums[th.where(close, 0.0, (sums - 1).abs()).argmax()].item()
        raise _fail(
            k, f"a row summing to {worst:.4g}", "each row of a 'probs' knowledge must sum to 1 (or use kind='mask')"
        )
    return out


# --------------------------------------------------------------------------------------------------
# Knowledge computed together
# --------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True, eq=False)
class KnowledgeGroup:
    """Several knowledge computed by one function of the observation (for example from one product).

    :param name: the group's name (for messages; its members keep their own names and keys).
    :param fn: batched function of the observation returning one output per member, in
        ``members`` order (a sequence, or a tensor whose first axis runs over the members).
    :param members: the members' names.
    """

    name: str
    fn: Callable[[Obs], Sequence[KnowledgeOutput]]
    members: tuple[str, ...]

    def outputs(self, obs: Obs) -> Sequence[KnowledgeOutput]:
        out = _call(f"knowledge group '{self.name}' ({', '.join(self.members)})", self.fn, obs)
        if len(out) != len(self.members):
            raise KnowledgeOutputError(
                f"knowledge group '{self.name}' returned {len(out)} outputs for its {len(self.members)} members "
                f"({', '.join(self.members)}); return one output per member, in that order"
            )
        return out


def evaluate_knowledge(knowledge: Sequence[Knowledge], obs: Obs, size: int | None = None) -> list[KnowledgeOutput]:
    """The outputs of ``knowledge`` on one batch, validated, in order.

    A group with several members here runs once: its outputs are handed to each member explicitly
    (nothing is cached between calls, so an in-place change to ``obs`` is always seen).
    """
    by_group: dict[int, Sequence[KnowledgeOutput]] = {}
    outs = []
    for k in knowledge:
        if k.group is None:
            outs.append(k(obs, size))
            continue
        raw = by_group.get(id(k.group))
        if raw is None:
            raw = by_group[id(k.group)] = k.group.outputs(obs)
        outs.append(k.finish(raw[k.group_index], obs, size))
    return outs


def evaluate_stacked(knowledge: Sequence[Knowledge], obs: Obs, size: int, dtype: th.dtype) -> th.Tensor:
    """The outputs of discrete ``knowledge`` on one batch, stacked ``(B, n, A)`` as ``dtype``."""
    return th.stack([o.to(dtype) for o in evaluate_knowledge(knowledge, obs, size)], dim=1)


def unbound(name: str, reason: str) -> Knowledge:
    """A placeholder for a saved knowledge whose code cannot be found; calling it raises."""

    def missing(obs: Obs) -> KnowledgeOutput:
        raise KnowledgeNotFoundError(
            f"knowledge '{name}' of this model is not available ({reason}); "
            "install or register it, or remove it from the knowledge set"
        )

    return Knowledge(name=name, fn=missing, kind="probs", description="(unbound)", validate=False)


# --------------------------------------------------------------------------------------------------
# A discrete output as the policy it stands for (the BC baselines and combinations read it so)
# --------------------------------------------------------------------------------------------------
def as_probs(kind: str, out: th.Tensor) -> th.Tensor:
    """A float discrete output of ``kind`` as probabilities: a mask becomes a uniform choice among its
    suggested actions (uniform over all of them where it suggests none, or where an abstaining knowledge's
    probabilities are a row of zeros)."""
    total = out.sum(dim=-1, keepdim=True)
    uniform = th.full_like(out, 1.0 / out.shape[-1])
    if kind == "probs":
        return th.where(total > 0, out, uniform)
    return th.where(total > 0, out / total.clamp_min(1), uniform)


def has_suggestion(kind: str, out: th.Tensor) -> th.Tensor:
    """Where a discrete output of ``kind`` suggests anything, ``(B,)`` bool."""
    if kind == "mask":
        return out.any(dim=-1) if out.dtype == th.bool else (out > 0).any(dim=-1)
    return (out.amax(dim=-1) - out.amin(dim=-1)) > 1e-6  # a uniform row suggests nothing


def as_policy(k: Knowledge, out: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """A discrete knowledge's output as the policy it stands for, and where it suggests anything.

    A mask becomes a uniform choice among the suggested actions (a row of zeros, no suggestion, becomes
    uniform over all actions); a probability output is itself.

    :return: ``(probs (B, A), suggests (B,) bool)``.
    """
    out = out.to(th.get_default_dtype()) if not th.is_floating_point(out) else out
    return as_probs(k.kind, out), has_suggestion(k.kind, out)


def speaks(k: Knowledge, out: KnowledgeOutput) -> th.Tensor:
    """Where a validated output of ``k`` has an opinion, ``(B,)`` bool: everywhere unless ``k`` abstains
    (``abstain=True``) and marks the row (a row of zeros for masks and probabilities, ``speaks`` for a
    Gaussian)."""
    if k.kind == "gaussian":
        return out[2] if len(out) == 3 else th.ones(out[0].shape[0], dtype=th.bool, device=out[0].device)
    if not k.abstain:
        return th.ones(out.shape[0], dtype=th.bool, device=out.device)
    return (out != 0).any(dim=-1)


def import_spec(spec: str, what: str, error: type[KgrlError]) -> Any:
    """The object a ``module:attribute`` spec names, or ``error`` naming the spec and the fix.

    Knowledge and regulations are both bound to code this way when they are not registered by name.

    :param spec: ``"module:attribute"``.
    :param what: what the spec is for, in the messages (``"knowledge"``, ``"regulation"``).
    :param error: the error class to raise.
    """
    module_name, _, attr = spec.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as e:
        raise error(
            f"{what} '{spec}': cannot import module '{module_name}' ({e}); "
            "check the name and that the module is on PYTHONPATH"
        ) from e
    if not hasattr(module, attr):
        raise error(f"{what} '{spec}': module '{module_name}' has no attribute '{attr}'")
    return getattr(module, attr)
