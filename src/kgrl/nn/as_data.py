"""Networks and spaces as plain data (JSON), and built back from it, so that a file can hold them without code.

A network is described by its layers' types and sizes only; its parameters travel apart, as tensors
(:mod:`kgrl.knowledge.learned` keeps them in safetensors). Only the layer types below are known: a
description names a type from this list or is refused, so reading one never imports or runs anything
the file chooses. The features extractors are rebuilt attribute by attribute (their ``forward`` reads
only the children listed here), not through their constructors, so what comes back is what was
described, even where a constructor's defaults change.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    CombinedExtractor,
    FlattenExtractor,
    NatureCNN,
)
from torch import nn

from kgrl.nn.extractors import MaxPool2x2, MiniGridCNN

# Layers without parameters or settings: the type is the whole description.
_PLAIN: dict[str, type[nn.Module]] = {
    "ReLU": nn.ReLU,
    "Tanh": nn.Tanh,
    "Identity": nn.Identity,
    "MaxPool2x2": MaxPool2x2,
}
# Features extractors: their class and the children their ``forward`` reads.
_EXTRACTORS: dict[str, tuple[type[BaseFeaturesExtractor], tuple[str, ...]]] = {
    "FlattenExtractor": (FlattenExtractor, ("flatten",)),
    "NatureCNN": (NatureCNN, ("cnn", "linear")),
    "MiniGridCNN": (MiniGridCNN, ("cnn",)),
    "CombinedExtractor": (CombinedExtractor, ("extractors",)),
}
KNOWN_LAYERS = (
    "Sequential",
    "ModuleDict",
    "Linear",
    "Conv2d",
    "Flatten",
    "ELU",
    "LeakyReLU",
    *_PLAIN,
    *_EXTRACTORS,
)


class DescriptionError(ValueError):
    """A module or space that has no description here, or a description that does not build."""


def _name_of(module: nn.Module) -> str:
    return f"{type(module).__module__}.{type(module).__qualname__}"


def _check_children(module: nn.Module, expected: tuple[str, ...]) -> None:
    found = tuple(name for name, _ in module.named_children())
    if sorted(found) != sorted(expected):
        raise DescriptionError(
            f"{_name_of(module)} has the parts {list(found)}, not the {list(expected)} kgrl knows for its type"
        )


def module_to_data(module: nn.Module) -> dict[str, Any]:
    """A JSON-able description of ``module``.

    :raises DescriptionError: if it holds a layer type not in :data:`KNOWN_LAYERS`.
    """
    t = type(module)
    if t is nn.Sequential:
        return {"type": "Sequential", "layers": [module_to_data(m) for m in module]}
    if t is nn.ModuleDict:
        return {"type": "ModuleDict", "modules": [[k, module_to_data(m)] for k, m in module.items()]}
    for name, (cls, children) in _EXTRACTORS.items():
        if t is cls:
            _check_children(module, children)
            return {
                "type": name,
                "features_dim": int(module.features_dim),  # type: ignore[attr-defined]
                "children": {c: module_to_data(getattr(module, c)) for c in children},
            }
    _check_children(module, ())
    if t is nn.Linear:
        return {
            "type": "Linear",
            "in_features": module.in_features,
            "out_features": module.out_features,
            "bias": module.bias is not None,
        }
    if t is nn.Conv2d:
        return {
            "type": "Conv2d",
            "in_channels": module.in_channels,
            "out_channels": module.out_channels,
            "kernel_size": list(module.kernel_size),
            "stride": list(module.stride),
            "padding": module.padding if isinstance(module.padding, str) else list(module.padding),
            "dilation": list(module.dilation),
            "groups": module.groups,
            "bias": module.bias is not None,
            "padding_mode": module.padding_mode,
        }
    if t is nn.Flatten:
        return {"type": "Flatten", "start_dim": module.start_dim, "end_dim": module.end_dim}
    if t is nn.ELU:
        return {"type": "ELU", "alpha": float(module.alpha)}
    if t is nn.LeakyReLU:
        return {"type": "LeakyReLU", "negative_slope": float(module.negative_slope)}
    for name, cls in _PLAIN.items():
        if t is cls:
            return {"type": name}
    raise DescriptionError(
        f"{_name_of(module)} is not a layer kgrl can write as data (it knows {', '.join(KNOWN_LAYERS)})"
    )


def module_from_data(data: Any, space: gym.Space | None = None) -> nn.Module:
    """The module ``data`` describes, with freshly initialised parameters (load the saved ones after).

    The global torch random state is left as it was: building a network to load its parameters into
    must not change what a run seeded before it draws.

    :param space: the observation space a features extractor in ``data`` reads.
    :raises DescriptionError: if ``data`` is not a description :func:`module_to_data` writes.
    """
    with th.random.fork_rng(devices=[]):
        try:
            return _build(data, space)
        except DescriptionError:
            raise
        except (KeyError, TypeError, ValueError, IndexError, AttributeError, RuntimeError, RecursionError) as e:
            raise DescriptionError(f"a layer's description does not build ({type(e).__name__}: {e})") from e


# Bounds on the sizes a description may declare, checked before anything is built: a file of a few KB
# must not make its reader allocate gigabytes. A layer's parameters are checked against the stored
# tensors (its module is built on torch's "meta" device, which allocates nothing, then given the file's
# tensors); what has no tensor (a space, a convolution's padding) is bounded here.
MAX_SIZE = 2**24  # any one declared size: a layer's width, a Discrete space's n
MAX_SPACE_ELEMENTS = 2**22  # numbers in one space's bounds (a 2048x2048 image), Dict spaces summed
MAX_CONV_SETTING = 64  # a convolution's kernel, stride, padding and dilation, in each dimension
MAX_LIST = 1024  # layers in one Sequential, entries in one Dict, dimensions of one shape


def _int(value: Any, low: int = -MAX_SIZE, high: int = MAX_SIZE) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise DescriptionError(f"expected an integer, got {str(value)[:60]!r}")
    if not low <= value <= high:
        raise DescriptionError(f"{str(value)[:60]} is outside the sizes kgrl reads ({low} to {high})")
    return value


def _list(value: Any) -> list[Any]:
    if not isinstance(value, list) or len(value) > MAX_LIST:
        raise DescriptionError(f"expected a list of at most {MAX_LIST} entries, got {str(value)[:60]!r}")
    return value


def _ints(value: Any, low: int = -MAX_SIZE, high: int = MAX_SIZE) -> tuple[int, ...]:
    return tuple(_int(v, low, high) for v in _list(value))


def _bool(value: Any) -> bool:
    if not isinstance(value, bool):
        raise DescriptionError(f"expected true or false, got {value!r}")
    return value


def _build(data: Any, space: gym.Space | None) -> nn.Module:
    if not isinstance(data, dict) or not isinstance(data.get("type"), str):
        raise DescriptionError(f"a layer's description is a mapping with a type, got {str(data)[:80]!r}")
    kind = data["type"]
    if kind == "Sequential":
        return nn.Sequential(*(_build(d, space) for d in _list(data["layers"])))
    if kind == "ModuleDict":
        pairs = _list(data["modules"])
        sub = space.spaces if isinstance(space, gym.spaces.Dict) else {}
        return nn.ModuleDict({str(k): _build(d, sub.get(k)) for k, d in pairs})
    if kind in _EXTRACTORS:
        cls, children = _EXTRACTORS[kind]
        if space is None:
            raise DescriptionError(f"a {kind} needs the observation space it reads")
        given = data["children"]
        if not isinstance(given, dict) or sorted(given) != sorted(children):
            raise DescriptionError(f"a {kind} has the parts {list(children)}, got {given!r:.80}")
        extractor = cls.__new__(cls)
        BaseFeaturesExtractor.__init__(extractor, space, _int(data["features_dim"], 1))
        for child in children:
            setattr(extractor, child, _build(given[child], space))
        return extractor
    if kind == "Linear":
        return nn.Linear(_int(data["in_features"], 1), _int(data["out_features"], 1), bias=_bool(data["bias"]))
    if kind == "Conv2d":
        padding = data["padding"]
        conv = (1, MAX_CONV_SETTING)
        return nn.Conv2d(
            _int(data["in_channels"], 1),
            _int(data["out_channels"], 1),
            _ints(data["kernel_size"], *conv),
            stride=_ints(data["stride"], *conv),
            padding=str(padding)[:10] if isinstance(padding, str) else _ints(padding, 0, MAX_CONV_SETTING),
            dilation=_ints(data["dilation"], *conv),
            groups=_int(data["groups"], 1),
            bias=_bool(data["bias"]),
            padding_mode=str(data["padding_mode"])[:10],
        )
    if kind == "Flatten":
        return nn.Flatten(_int(data["start_dim"]), _int(data["end_dim"]))
    if kind == "ELU":
        return nn.ELU(alpha=float(data["alpha"]))
    if kind == "LeakyReLU":
        return nn.LeakyReLU(negative_slope=float(data["negative_slope"]))
    if kind in _PLAIN:
        return _PLAIN[kind]()
    raise DescriptionError(f"unknown layer type {kind!r:.60} (kgrl knows {', '.join(KNOWN_LAYERS)})")


# --------------------------------------------------------------------------------------------------
# Spaces
# --------------------------------------------------------------------------------------------------
def _number(x: float | int) -> float | int | str:
    """A number as JSON: infinities and NaN as strings (JSON has no literal for them)."""
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)  # "inf", "-inf", "nan"
    return x


def _array_to_data(a: np.ndarray) -> dict[str, Any]:
    flat = a.reshape(-1)
    if flat.size and (flat == flat[0]).all():
        return {"fill": _number(flat[0].item())}
    return {"values": [_number(v) for v in flat.tolist()]}


def _array_from_data(data: dict[str, Any], shape: tuple[int, ...], dtype: np.dtype) -> np.ndarray:
    def num(v: Any) -> float | int:
        return float(v) if isinstance(v, str) else v

    if "fill" in data:
        return np.full(shape, num(data["fill"]), dtype=dtype)
    values = data["values"]
    if not isinstance(values, list) or len(values) != math.prod(shape):
        raise DescriptionError(f"a Box of shape {shape} needs {math.prod(shape)} bounds, got {str(values)[:60]!r}")
    return np.asarray([num(v) for v in values], dtype=dtype).reshape(shape)


def _elements(data: Any) -> int:
    """How many numbers the space ``data`` describes holds in its bounds (checked before any is built)."""
    kind = data["type"]
    if kind == "Box":
        return math.prod(_ints(data["shape"], 0))
    if kind == "MultiDiscrete":
        return len(_list(data["nvec"]))
    if kind == "MultiBinary":
        n = data["n"]
        return math.prod(_ints(n, 0)) if isinstance(n, list) else _int(n, 0)
    if kind == "Dict":
        return sum(_elements(s) for _, s in _list(data["spaces"]))
    return 1


def space_to_data(space: gym.Space) -> dict[str, Any]:
    """A JSON-able description of a Box, Discrete, MultiDiscrete, MultiBinary or Dict space (exact:
    the bounds' values come back bit for bit)."""
    if isinstance(space, gym.spaces.Box):
        return {
            "type": "Box",
            "shape": list(space.shape),
            "dtype": np.dtype(space.dtype).str,
            "low": _array_to_data(space.low),
            "high": _array_to_data(space.high),
        }
    if isinstance(space, gym.spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start)}
    if isinstance(space, gym.spaces.MultiDiscrete):
        return {
            "type": "MultiDiscrete",
            "nvec": space.nvec.tolist(),
            "start": space.start.tolist(),
            "dtype": np.dtype(space.dtype).str,
        }
    if isinstance(space, gym.spaces.MultiBinary):
        return {"type": "MultiBinary", "n": space.n if isinstance(space.n, int) else list(space.n)}
    if isinstance(space, gym.spaces.Dict):
        return {"type": "Dict", "spaces": [[k, space_to_data(s)] for k, s in space.spaces.items()]}
    raise DescriptionError(f"a {type(space).__name__} space cannot be written as data (Box, Discrete, Dict, ...)")


def space_from_data(data: Any) -> gym.Space:
    """The space :func:`space_to_data` described.

    :raises DescriptionError: if ``data`` is not such a description.
    """
    try:
        kind = data["type"]
        elements = _elements(data)
        if elements > MAX_SPACE_ELEMENTS:
            raise DescriptionError(
                f"a {str(kind)[:20]} space of {elements} numbers is larger than kgrl reads ({MAX_SPACE_ELEMENTS})"
            )
        if kind == "Box":
            shape, dtype = _ints(data["shape"]), np.dtype(data["dtype"])
            if dtype.kind not in "biuf":
                raise DescriptionError(f"a Box of dtype {dtype} is not a space kgrl writes")
            low, high = _array_from_data(data["low"], shape, dtype), _array_from_data(data["high"], shape, dtype)
            return gym.spaces.Box(low, high, shape, dtype)
        if kind == "Discrete":
            return gym.spaces.Discrete(_int(data["n"], 1), start=_int(data["start"]))
        if kind == "MultiDiscrete":
            dtype = np.dtype(data["dtype"])
            if dtype.kind not in "iu":
                raise DescriptionError(f"a MultiDiscrete of dtype {dtype} is not a space kgrl writes")
            return gym.spaces.MultiDiscrete(
                np.asarray(_ints(data["nvec"], 1), dtype=dtype),
                dtype=dtype,
                start=np.asarray(_ints(data["start"]), dtype=dtype),
            )
        if kind == "MultiBinary":
            n = data["n"]
            return gym.spaces.MultiBinary(_int(n, 1) if not isinstance(n, list) else list(_ints(n, 1)))
        if kind == "Dict":
            # An OrderedDict keeps the saved order (Gymnasium sorts the keys of a plain dict).
            return gym.spaces.Dict(OrderedDict((str(k), space_from_data(s)) for k, s in _list(data["spaces"])))
    except DescriptionError:
        raise
    except (KeyError, TypeError, ValueError, IndexError, OverflowError, RecursionError) as e:
        raise DescriptionError(f"a space's description does not build ({type(e).__name__}: {e})") from e
    raise DescriptionError(f"unknown space type {str(kind)[:60]!r}")


__all__ = [
    "KNOWN_LAYERS",
    "DescriptionError",
    "module_from_data",
    "module_to_data",
    "space_from_data",
    "space_to_data",
]
