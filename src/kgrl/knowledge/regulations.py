"""Regulations: named functions of the observation that forbid actions outright.

A knowledge (:mod:`kgrl.knowledge.base`) only suggests: the attention may follow it or not. A
:class:`Regulation` binds. It returns an allowed-action mask ``(B, A)``, 1 allowed and 0 forbidden, and a
policy that holds it gives the forbidden actions probability 0 in its final distribution, after the
attention, so that no weight can bring them back (action masking, as in sb3-contrib's MaskablePPO, but
declared and saved with the agent by name). Several regulations compose: the allowed set is the
intersection of theirs.

Like knowledge, a regulation's name is its identity. It is registered by name (:func:`regulation`),
resolves as ``module:attribute``, pickles as its name, and a saved model binds it again by name.
Regulations act on discrete actions only (see :func:`check_discrete`).
"""

from __future__ import annotations

import copyreg
import dataclasses
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import torch as th

from kgrl.errors import RegulationError, RegulationNotFoundError
from kgrl.knowledge.base import Obs, batch_size_of, import_spec

_REGISTRY: dict[str, Regulation] = {}
_UNBOUND = "(unbound)"


@dataclasses.dataclass(frozen=True, eq=False)
class Regulation:
    """One regulation: which actions are allowed, per state.

    :param name: its identity; a saved model records only this name.
    :param fn: batched function of the observation (as the policy receives it, on its device) returning
        the allowed actions ``(B, A)``: bool, int or float in {0, 1}, 1 allowed.
    :param n_actions: the number of actions it speaks for (None: any).
    :param description: one line for listings.
    """

    name: str
    fn: Callable[[Obs], th.Tensor]
    n_actions: int | None = None
    description: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"a regulation name must be a non-empty string, got {self.name!r}")

    @property
    def bound(self) -> bool:
        """False for the placeholder of a saved regulation whose code cannot be found."""
        return self.description != _UNBOUND

    def __call__(self, obs: Obs, n_actions: int) -> th.Tensor:
        """The allowed actions for a batch, ``(B, A)`` bool, checked."""
        try:
            out = self.fn(obs)
        except (RegulationError, RegulationNotFoundError):
            raise
        except Exception as e:
            raise RegulationError(f"regulation '{self.name}' raised {type(e).__name__}: {e}; fix the function") from e
        batch = batch_size_of(obs)
        if not isinstance(out, th.Tensor) or tuple(out.shape) != (batch, n_actions):
            got = f"shape {tuple(out.shape)}" if isinstance(out, th.Tensor) else f"a {type(out).__name__}"
            raise RegulationError(
                f"regulation '{self.name}' returned {got}; return a torch.Tensor of shape ({batch}, {n_actions}) "
                "(batch, actions), 1 where an action is allowed"
            )
        if out.dtype == th.bool:
            return out
        if out.is_complex() or not bool(((out == 0) | (out == 1)).all()):
            raise RegulationError(
                f"regulation '{self.name}' returned values outside {{0, 1}}; return 1 for allowed, 0 for forbidden"
            )
        return out != 0

    def check_action_space(self, n_actions: int | None) -> None:
        """Raise :class:`RegulationError` if it cannot act on this action space (``None``: continuous)."""
        if n_actions is None:
            raise RegulationError(
                f"regulation '{self.name}' forbids discrete actions, but this policy's actions are continuous; "
                "regulations apply to Discrete action spaces only (use PPO or A2C on a discrete env)"
            )
        if self.n_actions is not None and self.n_actions != n_actions:
            raise RegulationError(
                f"regulation '{self.name}' speaks for {self.n_actions} actions but the environment has {n_actions}; "
                "use a regulation written for this environment"
            )

    def __repr__(self) -> str:
        return f"Regulation({self.name!r})"

    def __copy__(self) -> Regulation:
        return self

    def __deepcopy__(self, memo: dict) -> Regulation:
        return self


def register_regulation(r: Regulation, *, overwrite: bool = False) -> Regulation:
    """Add ``r`` to the registry under ``r.name``."""
    if r.name in _REGISTRY and not overwrite and _REGISTRY[r.name] is not r:
        raise ValueError(f"regulation '{r.name}' is already registered; pass overwrite=True to replace it")
    _REGISTRY[r.name] = r
    return r


def unregister_regulation(name: str) -> Regulation:
    """Remove the regulation registered as ``name`` and return it."""
    try:
        return _REGISTRY.pop(name)
    except KeyError:
        raise RegulationNotFoundError(f"regulation '{name}' is not registered; nothing to remove") from None


def regulation(
    name: str | None = None,
    *,
    n_actions: int | None = None,
    description: str | None = None,
    registered: bool = True,
) -> Callable[[Callable[[Obs], th.Tensor]], Regulation]:
    """Decorator turning a batched function into a :class:`Regulation` (registered by default).

    Example::

        @kgrl.regulation("no_lava_ahead", n_actions=7)
        def no_lava_ahead(obs):
            allowed = torch.ones(obs.shape[0], 7, dtype=torch.bool, device=obs.device)
            allowed[:, 2] = obs[:, 0, 3, 5] != 9  # no forward step into lava
            return allowed
    """

    def wrap(fn: Callable[[Obs], th.Tensor]) -> Regulation:
        doc = (fn.__doc__ or "").strip().splitlines()
        r = Regulation(
            name=name or fn.__name__,
            fn=fn,
            n_actions=n_actions,
            description=description if description is not None else (doc[0] if doc else ""),
        )
        return register_regulation(r) if registered else r

    return wrap


def snapshot() -> dict[str, Regulation]:
    """A copy of the registry, for :func:`restore` (tests, notebooks trying regulations out)."""
    return dict(_REGISTRY)


def restore(snap: dict[str, Regulation]) -> None:
    """Make the registry what it was at ``snap``."""
    _REGISTRY.clear()
    _REGISTRY.update(snap)


def list_regulations() -> list[Regulation]:
    """Registered regulations, sorted by name."""
    return [_REGISTRY[n] for n in sorted(_REGISTRY)]


def get_regulation(spec: str | Regulation) -> Regulation:
    """A registered name or ``module:attribute`` (a :class:`Regulation` or a plain function) as a
    :class:`Regulation`, named by the spec so that a saved model can import it again."""
    if isinstance(spec, Regulation):
        return spec
    if not isinstance(spec, str):
        raise TypeError(f"a regulation must be given as a name or a Regulation, got {type(spec).__name__}")
    if spec in _REGISTRY:
        return _REGISTRY[spec]
    if ":" not in spec:
        known = ", ".join(sorted(_REGISTRY)) or "none"
        raise RegulationNotFoundError(
            f"unknown regulation '{spec}'; registered: {known}. Register it with @kgrl.regulation (import the "
            "module that defines it first) or give it as 'module:function'"
        )
    obj = import_spec(spec, "regulation", RegulationNotFoundError)
    if isinstance(obj, Regulation):
        return dataclasses.replace(obj, name=spec)
    if callable(obj):
        doc = (getattr(obj, "__doc__", None) or "").strip().splitlines()
        return Regulation(spec, obj, getattr(obj, "kgrl_n_actions", None), doc[0] if doc else "")
    raise RegulationNotFoundError(f"regulation '{spec}' is a {type(obj).__name__}, not a Regulation or a function")


def resolve_regulations(specs: Iterable[str | Regulation]) -> list[Regulation]:
    """Resolve several specs; names must be unique."""
    out = [get_regulation(s) for s in specs]
    names = [r.name for r in out]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise RegulationError(f"regulation given twice: {', '.join(dupes)}; each name may appear once")
    return out


def unbound_regulation(name: str, reason: str) -> Regulation:
    """A placeholder for a saved regulation whose code cannot be found; calling it raises."""

    def missing(obs: Obs) -> th.Tensor:
        raise RegulationNotFoundError(
            f"regulation '{name}' of this model is not available ({reason}); register it (import the module that "
            "defines it) or give it as 'module:function'"
        )

    return Regulation(name=name, fn=missing, description=_UNBOUND)


def bind_regulation(name: str) -> Regulation:
    """The regulation ``name`` stands for here, or an unbound placeholder if it cannot be found (what a saved
    model's names unpickle to: :func:`kgrl.load` then says which are missing)."""
    try:
        return get_regulation(name)
    except RegulationNotFoundError as e:
        return unbound_regulation(name, str(e))


def _reduce_regulation(r: Regulation) -> tuple[Any, tuple[str]]:
    return bind_regulation, (r.name,)


copyreg.pickle(Regulation, _reduce_regulation)


def allowed_actions(regulations: Sequence[Regulation], obs: Obs, n_actions: int) -> th.Tensor:
    """The actions every regulation allows, ``(B, A)`` bool: the intersection of their masks.

    :raises RegulationError: where a state has no allowed action left, naming the regulations and the state.
    """
    masks = [r(obs, n_actions) for r in regulations]
    allowed = masks[0]
    for m in masks[1:]:
        allowed = allowed & m
    empty = ~allowed.any(dim=-1)
    if bool(empty.any()):
        i = int(empty.nonzero()[0, 0])
        who = ", ".join(f"'{r.name}' allows {_actions(m[i])}" for r, m in zip(regulations, masks))
        raise RegulationError(
            f"the regulations allow no action in state {i} of the batch ({who}; observation: {_state(obs, i)}); "
            "fix the regulations so that every state leaves at least one action allowed"
        )
    return allowed


def _actions(mask: th.Tensor) -> str:
    allowed = mask.nonzero().flatten().tolist()
    return f"actions {allowed}" if allowed else "no action"


def _state(obs: Obs, i: int) -> str:
    """One state of a batch, shortened for a message."""
    if isinstance(obs, dict):
        return "{" + ", ".join(f"{k}: {_state(v, i)}" for k, v in obs.items()) + "}"
    flat = obs[i].flatten().tolist()
    text = ", ".join(f"{v:g}" for v in flat[:24])
    return f"shape {tuple(obs[i].shape)} [{text}{', ...' if len(flat) > 24 else ''}]"
