"""Knowledge specs: what a name given on the command line, in a config or in a saved model stands for.

Knowledge and regulations (knowledge of kind ``"regulation"``, :class:`~kgrl.knowledge.base.Regulation`)
resolve the same way, each refusing a name that stands for the other. A spec is one of

- a registered name (:mod:`kgrl.knowledge.registry`): ``get_key``;
- ``module:attribute``, a :class:`~kgrl.knowledge.base.Knowledge` or a plain function importable from
  ``module``: ``my_rules:always_forward``;
- knowledge only: the path of an exported agent, ending in ``.kgrl`` (:mod:`kgrl.knowledge.learned`);
- knowledge only: a combination of specs, ``a+b`` (per state, the first that suggests anything; summed means for
  continuous knowledge) or ``a|b`` (the union of masks), bracketed where parts are combinations
  themselves: ``(a|b)+c`` (:func:`combine`, the paper's KG1+KG2+KG3 of appendix A.1.4).

Every resolved knowledge is named by its spec, so a saved model that records only names binds the same
knowledge again in a fresh process. For the same reason a :class:`~kgrl.knowledge.base.Knowledge`
pickles as its name and unpickles through :func:`get_knowledge`; the reduction is registered here with
:mod:`copyreg` because resolving a name needs the registry, imports and artifacts, all above
:mod:`kgrl.knowledge.base`.
"""

from __future__ import annotations

import copyreg
import dataclasses
import itertools
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import torch as th

from kgrl.errors import (
    ConfigError,
    KgrlError,
    KnowledgeNotFoundError,
    KnowledgeSpaceError,
    RegulationError,
    RegulationNotFoundError,
)
from kgrl.knowledge import registry
from kgrl.knowledge.base import (
    REGULATION,
    Knowledge,
    Obs,
    ProbsOutput,
    RawOutput,
    Regulation,
    evaluate_discrete,
    evaluate_gaussian,
    import_spec,
    unbound,
)
from kgrl.knowledge.learned import ARTIFACT_SUFFIX, artifact_knowledge, is_artifact_spec, load_artifact


def get_knowledge(spec: str | Knowledge) -> Knowledge:
    """Resolve a spec (see the module docstring) to a :class:`Knowledge`.

    ``module:attribute`` may name a :class:`Knowledge` or a plain function; either way the returned
    knowledge is named by the spec string itself, so that a saved model can import it again.
    A plain function's kind is read from its ``kgrl_kind`` attribute (default ``"probs"``), whether it may
    abstain from ``kgrl_abstain`` (default False).
    """
    return _get(spec, regulation=False)


def get_regulation(spec: str | Regulation) -> Regulation:
    """A registered name or ``module:attribute`` (a :class:`Regulation` or a plain function) as a
    :class:`Regulation`, named by the spec so that a saved model can import it again."""
    found = _get(spec, regulation=True)
    assert isinstance(found, Regulation)
    return found


def _get(spec: str | Knowledge, regulation: bool) -> Knowledge:
    """What ``spec`` stands for, as knowledge or (``regulation``) as a regulation."""
    what = "regulation" if regulation else "knowledge"
    if isinstance(spec, Knowledge):
        found = spec
    elif isinstance(spec, str):
        found = _find(spec, regulation)
    else:
        given = "a regulation" if regulation else "knowledge"
        raise TypeError(
            f"{given} must be given as a name or a {'Regulation' if regulation else 'Knowledge'}, "
            f"got {type(spec).__name__}"
        )
    if found.is_regulation != regulation:
        other = "a regulation" if found.is_regulation else f"knowledge (kind {found.kind!r})"
        flag = "--regulations (regulations=...)" if found.is_regulation else "--knowledge (knowledge=...)"
        article = "a regulation" if regulation else "knowledge"
        raise _not_found(regulation)(f"{what} '{found.name}' is {other}, not {article}; give it with {flag}")
    return found


def _not_found(regulation: bool) -> type[KgrlError]:
    return RegulationNotFoundError if regulation else KnowledgeNotFoundError


def _find(spec: str, regulation: bool) -> Knowledge:
    """The registered knowledge or regulation ``spec`` names, a combination or an exported agent (knowledge
    only), or what ``module:attribute`` imports."""
    registered = registry.get(spec)
    if registered is not None:
        return registered
    if not regulation:
        # An exported agent's file is read as a file even where its path has a '+' or '|' in it (a run
        # directory named after a combination, as `kgrl reproduce` names them).
        is_file = spec.endswith(ARTIFACT_SUFFIX) and Path(spec).is_file()
        combined = _parse_combined(spec) if ("+" in spec or "|" in spec) and not is_file else None
        if combined is not None:
            return combined
        form = _split_form(spec)
        if form is not None and form[0] in _SPEC_FORMS:  # noisy(get_key,0.5) and the like
            return _SPEC_FORMS[form[0]](spec, form[1])
        if spec.endswith(ARTIFACT_SUFFIX):  # an exported agent
            return artifact_knowledge(spec)
    not_found = _not_found(regulation)
    what = "regulation" if regulation else "knowledge"
    if ":" not in spec:
        import difflib

        names = registry.registered_names(regulations=regulation)
        close = difflib.get_close_matches(spec, names, n=1, cutoff=0.6)
        hint = f" (did you mean {close[0]}?)" if close else ""
        decorator = "@kgrl.regulation (import the module that defines it first)" if regulation else "@kgrl.knowledge"
        raise not_found(
            f"unknown {what} '{spec}'{hint}; registered: {', '.join(names) or 'none'}. "
            f"Register it with {decorator} or give it as 'module:function'"
        )
    obj = import_spec(spec, what, not_found)
    if isinstance(obj, Knowledge):
        return dataclasses.replace(obj, name=spec)
    if callable(obj):
        doc = (getattr(obj, "__doc__", None) or "").strip().splitlines()
        common: dict[str, Any] = dict(
            name=spec, fn=obj, n_actions=getattr(obj, "kgrl_n_actions", None), description=doc[0] if doc else ""
        )
        if regulation or getattr(obj, "kgrl_kind", None) == REGULATION:
            return Regulation(**common)
        return Knowledge(
            **common,
            kind=getattr(obj, "kgrl_kind", "probs"),
            action_dim=getattr(obj, "kgrl_action_dim", None),
            abstain=bool(getattr(obj, "kgrl_abstain", False)),
        )
    kinds = "a Regulation or a function" if regulation else "a Knowledge or a function"
    raise not_found(f"{what} '{spec}' is a {type(obj).__name__}, not {kinds}")


# Knowledge made from other knowledge by a spec of the form ``NAME(ARGS)``: NAME -> a function of the spec
# and its arguments (split at top-level commas) that makes it. The wrappers register themselves here
# (kgrl.knowledge.quality), so that this module, below them, names none of them.
_SPEC_FORMS: dict[str, Callable[[str, list[str]], Knowledge]] = {}


def register_spec_form(name: str, make: Callable[[str, list[str]], Knowledge]) -> None:
    """Let specs ``name(ARG,...)`` resolve through ``make(spec, args)``; its first argument is a knowledge spec."""
    _SPEC_FORMS[name] = make


def split_outside_brackets(text: str, separator: str = ",") -> list[str]:
    """``text`` split at each ``separator`` outside brackets: ``noisy(get_key,0.5),open_door`` is two parts."""
    parts, depth, start = [], 0, 0
    for i, c in enumerate(text):
        depth += (c == "(") - (c == ")")
        if c == separator and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    return [*parts, text[start:]]


def _split_form(spec: str) -> tuple[str, list[str]] | None:
    """``(NAME, args)`` of a spec ``NAME(a,b,...)``, split at the commas outside brackets; None if it is none."""
    head, bracket, _ = spec.partition("(")
    if not bracket or not spec.endswith(")") or not head.isidentifier():
        return None
    inner, depth = spec[len(head) + 1 : -1], 0
    for c in inner:
        depth += (c == "(") - (c == ")")
        if depth < 0:
            return None  # NAME(a)+b or NAME(a)(b): the brackets close before the end
    return head, [part.strip() for part in split_outside_brackets(inner)]


def bind(name: str, *, regulation: bool = False) -> Knowledge:
    """What a saved model's name stands for here, or an unbound placeholder (``bound`` False) if it cannot be
    found: :func:`kgrl.load` then says which are missing."""
    try:
        return _get(name, regulation)
    except _not_found(regulation) as e:
        return unbound(name, str(e), regulation=regulation)


def bind_regulation(name: str) -> Knowledge:
    """:func:`bind` for a regulation (what a pickled :class:`Regulation` unpickles through)."""
    return bind(name, regulation=True)


def _reduce_knowledge(k: Knowledge) -> tuple[Any, tuple[str]]:
    return get_knowledge, (k.name,)


def _reduce_regulation(r: Regulation) -> tuple[Any, tuple[str]]:
    return bind_regulation, (r.name,)


copyreg.pickle(Knowledge, _reduce_knowledge)
copyreg.pickle(Regulation, _reduce_regulation)


def resolve(specs: Iterable[str | Knowledge]) -> list[Knowledge]:
    """Resolve several knowledge specs; names must be unique."""
    return _resolve_all(specs, regulation=False)


def resolve_regulations(specs: Iterable[str | Regulation]) -> list[Regulation]:
    """Resolve several regulation specs; names must be unique."""
    return [r for r in _resolve_all(specs, regulation=True) if isinstance(r, Regulation)]  # all are: checked


def _resolve_all(specs: Iterable[str | Knowledge], regulation: bool) -> list[Knowledge]:
    out = [_get(s, regulation) for s in specs]
    names = [k.name for k in out]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        what, error = ("regulation", RegulationError) if regulation else ("knowledge", KnowledgeSpaceError)
        raise error(f"{what} given twice: {', '.join(dupes)}; each name may appear once")
    return out


def with_source_knowledge(specs: Sequence[str]) -> list[str]:
    """``specs`` with, after each exported agent, the knowledge that agent was trained with (the names it
    learned keys for), each name once.

    The new agent's keys for those start from the ones the exported agent learned (:mod:`kgrl.knowledge.learned`),
    so the exported agent brings its knowledge set and how it attended to it: the paper's "inner knowledge
    policy and embeddings learned in Unlock" (section 5.1, Figure 5).

    Names in the file are data: only a name that is registered in this process (built in, or registered by
    code the user imported), or a combination of such names, is taken from it. Anything else, a
    ``module:function`` or a path above all, would make reading a file someone sent run the code it names.

    :raises KnowledgeNotFoundError: if the artifact names knowledge that is not registered here; the message
        says how to give it on the command line instead, which is the user's choice to make.
    """
    given = set(specs)
    out: list[str] = []
    for spec in specs:
        if spec not in out:
            out.append(spec)
        if is_artifact_spec(spec):
            names = [name for name in load_artifact(spec)["keys"] if name not in given and name not in out]
            foreign = [name for name in names if not is_registered_name(name)]
            if foreign:
                shown = ", ".join(repr(n[:80]) for n in foreign[:3]) + (", ..." if len(foreign) > 3 else "")
                raise KnowledgeNotFoundError(
                    f"knowledge '{spec}' names knowledge that is not registered here ({shown}); kgrl does not import "
                    "names a file gives: if you trust that code, give it yourself in --knowledge beside the file, "
                    "or register it with @kgrl.knowledge in a module you import"
                )
            out += names
    return out


def is_registered_name(name: str) -> bool:
    """Whether ``name`` resolves without importing or reading anything: registered in this process, or a
    combination (``a+b``, ``a|b``) of registered names."""
    if not isinstance(name, str):
        return False
    if registry.get(name) is not None:
        return True
    form = _split_form(name)
    if form is not None and form[0] in _SPEC_FORMS:  # a wrapper of a registered name; its numbers are data
        return bool(form[1]) and is_registered_name(form[1][0])
    try:
        split = _split_top(name)
    except KnowledgeNotFoundError:
        return False
    return split is not None and all(split[1]) and all(is_registered_name(p) for p in split[1])


def spec_names(specs: Iterable[str | Knowledge]) -> list[str]:
    """The names of knowledge specs without resolving them (a string is its own name)."""
    return [s if isinstance(s, str) else s.name for s in specs]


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
    existing = registry.get(combined.name)
    if existing is not None and existing.recipe == combined.recipe:
        return existing  # the same combination again
    if existing is not None:
        raise ValueError(
            f"knowledge '{combined.name}' is already registered as something else; give the combination another "
            "name (combine(..., name=...))"
        )
    return registry.register(combined)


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

        def summed(obs: Obs) -> RawOutput:
            outs = evaluate_gaussian(ks, obs)
            mean = th.stack([o.mean for o in outs]).sum(dim=0)
            return mean, outs[0].log_std.expand_as(mean)

        return Knowledge(
            cname, summed, "gaussian", action_dim=ks[0].action_dim, description=f"combined: {cname}", **inherited
        )
    n_actions = next((k.n_actions for k in ks if k.n_actions is not None), None)
    if mode == "union":

        def union(obs: Obs) -> th.Tensor:
            return th.stack([o.values for o in evaluate_discrete(ks, obs)]).amax(dim=0)

        return Knowledge(cname, union, "mask", n_actions=n_actions, description=f"union of {cname}", **inherited)
    out_kind = "mask" if kinds == {"mask"} else "probs"

    def first(obs: Obs) -> th.Tensor:
        parts = evaluate_discrete(ks, obs)  # a group among the parts runs once
        if out_kind == "probs":
            parts = [ProbsOutput(p.as_probs()) for p in parts]
        result = parts[-1].values
        # Walk from the lowest priority up so the first suggesting part wins.
        for p in parts[-2::-1]:
            result = th.where(p.suggests()[:, None], p.values, result)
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
