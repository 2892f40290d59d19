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

Knowledge computed together is declared together: :func:`knowledge_group` makes several named
knowledge from one function that returns all their outputs, and a policy holding several members calls
that function once per forward pass (:func:`evaluate_knowledge`), the way MaskablePPO hands its
``action_masks`` down explicitly. Nothing is memoised between calls.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import itertools
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any, Union

import torch as th

from kgrl.errors import (
    ConfigError,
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
_PROB_RTOL = 1e-5  # torch.allclose's default, as the check used before


def space_layout(space: Any) -> Any:
    """A space's type and shape(s), as messages and compatibility checks compare them."""
    if hasattr(space, "spaces") and isinstance(space.spaces, dict):
        return {k: space_layout(v) for k, v in space.spaces.items()}
    shape = tuple(space.shape) if getattr(space, "shape", None) is not None else ()
    if hasattr(space, "nvec"):
        shape = tuple(int(n) for n in space.nvec)
    elif hasattr(space, "n"):
        shape = (int(space.n),)
    dtype = getattr(space, "dtype", None)
    return f"{type(space).__name__}{shape}" + (f" {dtype}" if dtype is not None else "")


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
        by :func:`knowledge_group`); ``fn`` then picks this member's output from the group's.
    :param group_index: this member's position in the group's outputs.
    :param recipe: for a :func:`combine` result, its mode and its parts' names.
    :param observation_space: the observation space it was made for, where it knows it (an exported
        agent does); a policy with another one refuses it.
    :param carried_keys: knowledge keys by name that come with it (an exported agent's learned keys):
        a new agent's keys for those names start from them.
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

    # A Knowledge pickles as its name and unpickles through the registry or its ``module:attribute``:
    # saved models (SB3 pickles ``policy_kwargs``) never carry code.
    def __reduce__(self) -> tuple[Any, tuple[str]]:
        return get_knowledge, (self.name,)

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
        if not (isinstance(out, tuple) and len(out) == 2):
            raise _fail(k, f"a {type(out).__name__}", "a 'gaussian' knowledge must return (mean, log_std)")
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
    ok = (out >= 0).all() & ((sums - 1).abs() <= _PROB_ATOL + _PROB_RTOL).all()
    if not bool(ok):
        if not bool(th.isfinite(out).all()):
            raise _fail(k, "non-finite probabilities (NaN or inf)", "return finite values")
        if bool((out < 0).any()):
            raise _fail(k, f"a negative probability {out.min().item():.4g}", "probabilities must be >= 0")
        worst = sums[(sums - 1).abs().argmax()].item()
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


def _member_output(group: KnowledgeGroup, index: int, obs: Obs) -> KnowledgeOutput:
    return group.outputs(obs)[index]


def knowledge_group(
    name: str,
    fn: Callable[[Obs], Sequence[KnowledgeOutput]],
    members: Sequence[str | tuple[str, str]],
    *,
    kind: str = "probs",
    n_actions: int | None = None,
    action_dim: int | None = None,
    registered: bool = True,
) -> tuple[Knowledge, ...]:
    """Declare knowledge that is computed together; returns the members, registered by default.

    Each member is an ordinary :class:`Knowledge` (its own name, key and validation; called alone it
    runs the group's function and picks its output). A policy that holds several members of one group
    calls the function once per batch (:func:`evaluate_knowledge`).

    Example::

        def both(obs):
            near = obs[:, 0] < 0.5
            return th.stack([near, ~near]).float()  # (2, B, A): one mask per member

        left, right = kgrl.knowledge_group("sides", both, ["go_left", "go_right"], kind="mask", n_actions=2)

    :param members: names, or ``(name, description)`` pairs, in the order ``fn`` returns them.
    """
    pairs = [(m, "") if isinstance(m, str) else (m[0], m[1]) for m in members]
    names = tuple(n for n, _ in pairs)
    if len(set(names)) != len(names) or not names:
        raise ValueError(f"knowledge group '{name}' needs distinct member names, got {list(names)}")
    group = KnowledgeGroup(name, fn, names)
    out = []
    for i, (member, description) in enumerate(pairs):
        k = Knowledge(
            name=member,
            fn=functools.partial(_member_output, group, i),
            kind=kind,
            n_actions=n_actions,
            action_dim=action_dim,
            description=description,
            group=group,
            group_index=i,
        )
        out.append(register(k) if registered else k)
    return tuple(out)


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


# --------------------------------------------------------------------------------------------------
# Registry
# --------------------------------------------------------------------------------------------------
_REGISTRY: dict[str, Knowledge] = {}


def register(k: Knowledge, *, overwrite: bool = False) -> Knowledge:
    """Add ``k`` to the registry under ``k.name``."""
    if k.name in _REGISTRY and not overwrite and _REGISTRY[k.name] is not k:
        raise ValueError(f"knowledge '{k.name}' is already registered; pass overwrite=True to replace it")
    _REGISTRY[k.name] = k
    return k


def knowledge(
    name: str | None = None,
    *,
    kind: str = "probs",
    n_actions: int | None = None,
    action_dim: int | None = None,
    description: str | None = None,
    registered: bool = True,
) -> Callable[[Callable[[Obs], KnowledgeOutput]], Knowledge]:
    """Decorator turning a batched function into a :class:`Knowledge` (registered by default).

    Example::

        @kgrl.knowledge("always_forward", kind="mask", n_actions=7)
        def always_forward(obs):
            mask = torch.zeros(obs.shape[0], 7, device=obs.device)
            mask[:, 2] = 1
            return mask
    """

    def wrap(fn: Callable[[Obs], KnowledgeOutput]) -> Knowledge:
        doc = (fn.__doc__ or "").strip().splitlines()
        k = Knowledge(
            name=name or fn.__name__,
            fn=fn,
            kind=kind,
            n_actions=n_actions,
            action_dim=action_dim,
            description=description if description is not None else (doc[0] if doc else ""),
        )
        return register(k) if registered else k

    return wrap


def list_knowledge() -> list[Knowledge]:
    """Registered knowledge, sorted by name."""
    _load_builtins()
    return [_REGISTRY[n] for n in sorted(_REGISTRY)]


def _load_builtins() -> None:
    # Imported for their registrations; they depend on torch alone.
    from kgrl.knowledge import fetch, minigrid  # noqa: F401


def get_knowledge(spec: str | Knowledge) -> Knowledge:
    """Resolve a registered name or ``module:attribute`` to a :class:`Knowledge`.

    ``module:attribute`` may name a :class:`Knowledge` or a plain function; either way the returned
    knowledge is named by the spec string itself, so that a saved model can import it again.
    A plain function's kind is read from its ``kgrl_kind`` attribute (default ``"probs"``).
    """
    if isinstance(spec, Knowledge):
        return spec
    if not isinstance(spec, str):
        raise TypeError(f"knowledge must be given as a name or a Knowledge, got {type(spec).__name__}")
    _load_builtins()
    if spec in _REGISTRY:
        return _REGISTRY[spec]
    # An exported agent's file is read as a file even where its path has a '+' or '|' in it (a run
    # directory named after a combination, as `kgrl reproduce` names them).
    is_file = spec.endswith(".kgrl") and Path(spec).is_file()
    combined = _parse_combined(spec) if ("+" in spec or "|" in spec) and not is_file else None
    if combined is not None:
        return combined
    if spec.endswith(".kgrl"):  # an exported agent (kgrl.knowledge.learned)
        from kgrl.knowledge.learned import artifact_knowledge

        return artifact_knowledge(spec)
    if ":" not in spec:
        known = ", ".join(sorted(_REGISTRY)) or "none"
        raise KnowledgeNotFoundError(
            f"unknown knowledge '{spec}'; registered: {known}. "
            "Register it with @kgrl.knowledge or give it as 'module:function'"
        )
    module_name, _, attr = spec.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as e:
        raise KnowledgeNotFoundError(
            f"knowledge '{spec}': cannot import module '{module_name}' ({e}); "
            "check the name and that the module is on PYTHONPATH"
        ) from e
    try:
        obj = getattr(module, attr)
    except AttributeError as e:
        raise KnowledgeNotFoundError(f"knowledge '{spec}': module '{module_name}' has no attribute '{attr}'") from e
    if isinstance(obj, Knowledge):
        return dataclasses.replace(obj, name=spec)
    if callable(obj):
        doc = (getattr(obj, "__doc__", None) or "").strip().splitlines()
        return Knowledge(
            name=spec,
            fn=obj,
            kind=getattr(obj, "kgrl_kind", "probs"),
            n_actions=getattr(obj, "kgrl_n_actions", None),
            action_dim=getattr(obj, "kgrl_action_dim", None),
            description=doc[0] if doc else "",
        )
    raise KnowledgeNotFoundError(f"knowledge '{spec}' is a {type(obj).__name__}, not a Knowledge or a function")


def resolve(specs: Iterable[str | Knowledge]) -> list[Knowledge]:
    """Resolve several specs; names must be unique."""
    out = [get_knowledge(s) for s in specs]
    names = [k.name for k in out]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise KnowledgeSpaceError(f"knowledge given twice: {', '.join(dupes)}; each name may appear once")
    return out


def spec_names(specs: Iterable[str | Knowledge]) -> list[str]:
    """The names of knowledge specs without resolving them (a string is its own name)."""
    return [s if isinstance(s, str) else s.name for s in specs]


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
# Combining knowledge (the paper's KG1+KG2+KG3, used by the BC baselines)
# --------------------------------------------------------------------------------------------------
def _as_probs(kind: str, out: th.Tensor) -> th.Tensor:
    if kind == "probs":
        return out
    total = out.sum(dim=-1, keepdim=True)
    uniform = th.full_like(out, 1.0 / out.shape[-1])
    return th.where(total > 0, out / total.clamp_min(1), uniform)


def _has_suggestion(kind: str, out: th.Tensor) -> th.Tensor:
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
    return _as_probs(k.kind, out), _has_suggestion(k.kind, out)


def as_one(specs: Sequence[str | Knowledge]) -> Knowledge:
    """The knowledge ``specs`` as one: itself if there is one, else their :func:`combine` (in order,
    first suggestion for discrete knowledge, summed means for continuous)."""
    ks = resolve(specs)
    if not ks:
        raise ConfigError("the knowledge set to combine is empty; give --knowledge NAME,...")
    return ks[0] if len(ks) == 1 else combine(*ks)


COMBINE_SEPARATORS = {"first": "+", "sum": "+", "union": "|"}


def combine(*parts: str | Knowledge, name: str | None = None, mode: str | None = None) -> Knowledge:
    """Merge non-conflicting knowledge into one (paper A.1.4: KG1+KG2+KG3).

    The result is registered under its name, so that a policy holding it saves and loads like any
    other knowledge. Its default name also resolves by itself in a fresh process, where the parts do:
    ``get_knowledge("a+b+c")`` is ``combine("a", "b", "c")`` and ``"a|b"`` is ``combine("a", "b",
    mode="union")``. Under a name of your own, call ``combine`` again (in the module that defines your
    knowledge, say) before loading.

    :param parts: the knowledge to merge, in priority order.
    :param name: name of the result (default: the parts' names joined by ``+``, or by ``|`` for
        ``mode="union"``).
    :param mode: discrete knowledge: ``"first"`` (per state, the first part that suggests anything;
        the default) or ``"union"`` (masks only: every action any part suggests). Continuous
        knowledge: ``"sum"`` of the means (parts that are zero where the others act, as the paper's
        Fetch rules), with the log-std of the first part; the default.
    :raises ValueError: if the name is registered already for other knowledge.
    """
    combined = _combined(resolve(parts), name, mode)
    existing = _REGISTRY.get(combined.name)
    if existing is not None and existing.recipe == combined.recipe:
        return existing  # the same combination again
    if existing is not None:
        raise ValueError(
            f"knowledge '{combined.name}' is already registered as something else; give the combination another "
            "name (combine(..., name=...))"
        )
    return register(combined)


def _combined(ks: list[Knowledge], name: str | None, mode: str | None) -> Knowledge:
    """The combination of ``ks`` (not registered)."""
    if not ks:
        raise ValueError("combine needs at least one knowledge")
    kinds = {k.kind for k in ks}
    continuous = kinds == {"gaussian"}
    if "gaussian" in kinds and not continuous:
        raise ValueError("cannot combine discrete and continuous knowledge")
    mode = mode or ("sum" if continuous else "first")
    if continuous and mode != "sum":
        raise ValueError(f"continuous knowledge combines with mode='sum', not {mode!r}")
    if not continuous and mode not in ("first", "union"):
        raise ValueError(f"unknown combine mode {mode!r}; use 'first' or 'union'")
    if mode == "union" and kinds != {"mask"}:
        raise ValueError("mode='union' combines masks only; use mode='first'")
    cname = name or COMBINE_SEPARATORS[mode].join(_part_name(k.name) for k in ks)
    recipe = (mode, tuple(k.name for k in ks))
    # What the parts know of their observations, and the keys they carry, pass to the combination.
    inherited: dict[str, Any] = {
        "recipe": recipe,
        "observation_space": next((k.observation_space for k in ks if k.observation_space is not None), None),
        "carried_keys": {n: key for k in ks for n, key in (k.carried_keys or {}).items()} or None,
    }
    if continuous:

        def summed(obs: Obs) -> KnowledgeOutput:
            outs = evaluate_knowledge(ks, obs)
            mean = th.stack([o[0] for o in outs]).sum(dim=0)
            return mean, outs[0][1].expand_as(mean)

        return Knowledge(
            cname, summed, "gaussian", action_dim=ks[0].action_dim, description=f"combined: {cname}", **inherited
        )
    n_actions = next((k.n_actions for k in ks if k.n_actions is not None), None)
    if mode == "union":

        def union(obs: Obs) -> th.Tensor:
            return th.stack(evaluate_knowledge(ks, obs)).amax(dim=0)

        return Knowledge(cname, union, "mask", n_actions=n_actions, description=f"union of {cname}", **inherited)
    out_kind = "mask" if kinds == {"mask"} else "probs"

    def first(obs: Obs) -> th.Tensor:
        outs = evaluate_knowledge(ks, obs)  # a group among the parts runs once
        if out_kind == "probs":
            outs = [_as_probs(k.kind, o) for k, o in zip(ks, outs)]
        result = outs[-1]
        # Walk from the lowest priority up so the first suggesting part wins.
        for k, o in zip(ks[-2::-1], outs[-2::-1]):
            result = th.where(_has_suggestion(k.kind if out_kind == "mask" else "probs", o)[:, None], o, result)
        return result

    return Knowledge(
        cname, first, out_kind, n_actions=n_actions, description=f"first suggestion of {cname}", **inherited
    )


def _part_name(name: str) -> str:
    """A part's name inside a combination's default name: bracketed if it is a combination itself, so
    that ``(a|b)+c`` and ``a|(b+c)`` stay apart."""
    return f"({name})" if any(c in name for c in "+|") else name


def _split_top(spec: str) -> tuple[str, list[str]] | None:
    """``(separator, parts)`` of a combination's name, split outside brackets; None if it is none."""
    depth, cuts, seps = 0, [], set()
    for i, c in enumerate(spec):
        depth += c == "("
        depth -= c == ")"
        if depth == 0 and c in "+|":
            cuts.append(i)
            seps.add(c)
    if not cuts:
        return None
    if len(seps) > 1:
        raise KnowledgeNotFoundError(
            f"knowledge '{spec}' mixes '+' and '|' at one level; bracket the inner combination, e.g. (a|b)+c"
        )
    bounds = [-1, *cuts, len(spec)]
    parts = [spec[a + 1 : b].strip() for a, b in itertools.pairwise(bounds)]
    return seps.pop(), [p[1:-1] if p.startswith("(") and p.endswith(")") else p for p in parts]


def _parse_combined(spec: str) -> Knowledge | None:
    """``"a+b"`` or ``"a|b"`` (parts bracketed where they are combinations) as the combination of its
    parts; None if it names no parts."""
    split = _split_top(spec)
    if split is None or not all(split[1]):
        return None
    sep, parts = split
    try:
        ks = resolve(parts)
    except KnowledgeNotFoundError as e:
        raise KnowledgeNotFoundError(f"knowledge '{spec}' is the combination of {', '.join(parts)}, but {e}") from e
    return _combined(ks, spec, "union" if sep == "|" else None)
