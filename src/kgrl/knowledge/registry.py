"""The knowledge registry: knowledge and regulations by name, for specs, saved models and ``kgrl knowledge list``.

A regulation is knowledge of kind ``"regulation"`` (:class:`~kgrl.knowledge.base.Regulation`): it is
registered here too, by the same decorator (:func:`regulation` is :func:`knowledge` with that kind), so
that one name stands for one thing whichever flag it is given to.

A name registered here resolves to its :class:`~kgrl.knowledge.base.Knowledge` in this process; a saved
model records names only, so the module that registers a user's knowledge must be imported before the
model is loaded (or the knowledge given as ``module:function``, :mod:`kgrl.knowledge.resolve`). The
package registers the paper's rules (:mod:`kgrl.knowledge.minigrid`, :mod:`kgrl.knowledge.fetch`) when
it is imported.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Iterator, Mapping, Sequence

from kgrl.errors import KnowledgeNotFoundError
from kgrl.knowledge.base import REGULATION, Knowledge, KnowledgeGroup, Obs, RawOutput, Regulation

_REGISTRY: dict[str, Knowledge] = {}


def register(k: Knowledge, *, overwrite: bool = False) -> Knowledge:
    """Add ``k`` (knowledge or a regulation) to the registry under ``k.name``."""
    if k.name in _REGISTRY and not overwrite and _REGISTRY[k.name] is not k:
        what = k.errors.what
        raise ValueError(f"{what} '{k.name}' is already registered; pass overwrite=True to replace it")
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
    abstain: bool = False,
) -> Callable[[Callable[[Obs], RawOutput]], Knowledge]:
    """Decorator turning a batched function into a :class:`Knowledge` (registered by default).

    :param kind: ``"mask"``, ``"probs"``, ``"gaussian"``, or ``"regulation"`` for a :class:`Regulation`
        (as :func:`regulation` makes one).
    :param abstain: the function may say "no opinion" in a state: a row of zeros for ``"mask"`` and
        ``"probs"``, a third output ``speaks`` for ``"gaussian"`` (:mod:`kgrl.knowledge.base`). The policy
        then gives it weight 0 there. False (the default) keeps the paper's semantics.

    Example::

        @kgrl.knowledge("always_forward", kind="mask", n_actions=7)
        def always_forward(obs):
            mask = torch.zeros(obs.shape[0], 7, device=obs.device)
            mask[:, 2] = 1
            return mask
    """

    def wrap(fn: Callable[[Obs], RawOutput]) -> Knowledge:
        doc = (fn.__doc__ or "").strip().splitlines()
        named, described = name or fn.__name__, description if description is not None else (doc[0] if doc else "")
        k: Knowledge
        if kind == REGULATION:
            k = Regulation(named, fn, n_actions=n_actions, description=described)
        else:
            k = Knowledge(named, fn, kind, n_actions, action_dim, described, abstain=abstain)
        return register(k) if registered else k

    return wrap


def regulation(
    name: str | None = None,
    *,
    n_actions: int | None = None,
    description: str | None = None,
    registered: bool = True,
) -> Callable[[Callable[[Obs], RawOutput]], Regulation]:
    """Decorator turning a batched function into a :class:`Regulation` (registered by default):
    :func:`knowledge` with ``kind="regulation"``.

    Example::

        @kgrl.regulation("no_lava_ahead", n_actions=7)
        def no_lava_ahead(obs):
            allowed = torch.ones(obs.shape[0], 7, dtype=torch.bool, device=obs.device)
            allowed[:, 2] = obs[:, 0, 3, 5] != 9  # no forward step into lava
            return allowed
    """
    declare = knowledge(name, kind=REGULATION, n_actions=n_actions, description=description, registered=registered)

    def wrap(fn: Callable[[Obs], RawOutput]) -> Regulation:
        r = declare(fn)
        assert isinstance(r, Regulation)
        return r

    return wrap


def unregister(name: str) -> Knowledge:
    """Remove the knowledge (or regulation) registered as ``name`` and return it."""
    try:
        return _REGISTRY.pop(name)
    except KeyError:
        raise KnowledgeNotFoundError(f"knowledge '{name}' is not registered; nothing to remove") from None


def get(name: str) -> Knowledge | None:
    """The knowledge (or regulation) registered as ``name``, or None (a spec that is not a plain name is
    resolved by :func:`kgrl.knowledge.resolve.get_knowledge`)."""
    return _REGISTRY.get(name)


def registered_names(regulations: bool = False) -> list[str]:
    """The registered knowledge's names (the regulations' with ``regulations=True``), sorted."""
    return sorted(n for n, k in _REGISTRY.items() if k.is_regulation == regulations)


def list_knowledge() -> list[Knowledge]:
    """Registered knowledge (not the regulations), sorted by name."""
    return [_REGISTRY[n] for n in registered_names()]


def list_regulations() -> list[Knowledge]:
    """Registered regulations, sorted by name."""
    return [_REGISTRY[n] for n in registered_names(regulations=True)]


def snapshot() -> dict[str, Knowledge]:
    """A copy of the registry, for :func:`restore`."""
    return dict(_REGISTRY)


def restore(snap: Mapping[str, Knowledge]) -> None:
    """Make the registry what it was at ``snap``: what was registered since is gone, what was replaced
    is back."""
    _REGISTRY.clear()
    _REGISTRY.update(snap)


@contextlib.contextmanager
def isolated() -> Iterator[None]:
    """Undo on exit whatever the block registers or replaces (tests, notebooks trying knowledge out)."""
    snap = snapshot()
    try:
        yield
    finally:
        restore(snap)


def _member_output(group: KnowledgeGroup, index: int, obs: Obs) -> RawOutput:
    return group.outputs(obs)[index]


def knowledge_group(
    name: str,
    fn: Callable[[Obs], Sequence[RawOutput]],
    members: Sequence[str | tuple[str, str]],
    *,
    kind: str = "probs",
    n_actions: int | None = None,
    action_dim: int | None = None,
    registered: bool = True,
    abstain: bool = False,
) -> tuple[Knowledge, ...]:
    """Declare knowledge that is computed together; returns the members, registered by default.

    Each member is an ordinary :class:`Knowledge` (its own name, key and validation; called alone it
    runs the group's function and picks its output). A policy that holds several members of one group
    calls the function once per batch (:func:`kgrl.knowledge.base.evaluate_knowledge`).

    Example::

        def both(obs):
            near = obs[:, 0] < 0.5
            return th.stack([near, ~near]).float()  # (2, B, A): one mask per member

        left, right = kgrl.knowledge_group(
            "sides", both, ["go_left", "go_right"], kind="mask", n_actions=2
        )

    :param members: names, or ``(name, description)`` pairs, in the order ``fn`` returns them.
    :param abstain: the members may say "no opinion" in a state (see :func:`knowledge`).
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
            abstain=abstain,
        )
        out.append(register(k) if registered else k)
    return tuple(out)
