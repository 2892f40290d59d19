"""A trained agent's inner actor, exported as knowledge for another agent (paper Figure 5, Table 3).

``kgrl knowledge export RUN_DIR --name NAME`` (or :func:`kgrl.policies.export.export_agent` and
:func:`save_artifact`) writes a ``.kgrl`` file holding:

- the inner actor, with what it needs to read observations: the features extractor, the actor's
  layers and its action head (not the critic, not the attention);
- the agent's learned knowledge keys, by name;
- the observation and action spaces it was trained on, and where it came from.

Any knowledge spec ending in ``.kgrl`` is such a file (:func:`artifact_knowledge`), wherever a knowledge
name is accepted; the knowledge is named by the spec itself, so a model that used it re-binds it on
load from the same path. As knowledge it gives the inner actor's action probabilities (discrete) or
its Gaussian (continuous: the squashed mean in the action space's units and the log-std).

Keys: a new agent's keys for knowledge it does not have yet start from the keys the artifact carries
under the same names (the source agent's keys for, say, ``get_key`` and ``open_door``); the artifact's
own key starts fresh, since the source agent had none for itself (its inner key is a function of the
state, not one vector).

The file holds data, not code: a safetensors file of the actor's parameters and the keys, whose header
is JSON: the actor's layers by type and size (:mod:`kgrl.nn.as_data`; kgrl rebuilds them), the spaces,
the key names, where it came from, the kgrl version that wrote it and a hash of the whole content.
Reading one never unpickles, so opening a file someone sent you runs nothing it carries. A file of the
older pickle format is refused; ``kgrl knowledge convert OLD --out NEW`` rewrites one (it unpickles
``OLD``: only for files you trust).

This module holds what an artifact is (:class:`InnerActor`, the format) and reads and writes the files;
taking the inner actor out of a trained SB3 model needs the KGRL policies, so it sits above them, in
:mod:`kgrl.policies.export`.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from safetensors import safe_open
from safetensors.torch import save_file
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.sac.policies import LOG_STD_MAX, LOG_STD_MIN
from torch import nn
from torch.nn import functional as F

from kgrl.errors import ConfigError, KnowledgeNotFoundError
from kgrl.knowledge.base import Knowledge, Obs
from kgrl.nn.as_data import DescriptionError, module_from_data, module_to_data, space_from_data, space_to_data
from kgrl.version import __version__

ARTIFACT_SUFFIX = ".kgrl"
# The artifact's layout (the header :func:`load_artifact` reads); a reader refuses any other. Format 1 was
# a ``torch.save`` pickle, which :func:`convert_pickle_artifact` rewrites.
ARTIFACT_FORMAT = 2
_HEADER = "kgrl_artifact"  # the safetensors metadata entry that holds the JSON header
# Keys pass through the attention's dot products and softmax (paper section 4): far larger numbers overflow.
MAX_KEY = 1e4


class InnerActor(nn.Module):
    """A trained agent's inner policy on its own: observations in, logits or a pre-tanh Gaussian out.

    :param log_std: continuous only: a module of the latent code (SAC's actor) or a state-independent
        parameter (PPO's ``log_std``).
    """

    def __init__(
        self,
        observation_space: gym.Space,
        action_space: gym.Space,
        features_extractor: nn.Module,
        latent: nn.Module,
        head: nn.Module,
        log_std: nn.Module | nn.Parameter | None,
        normalize_images: bool,
    ):
        super().__init__()
        self.observation_space = observation_space
        self.action_space = action_space
        self.features_extractor = features_extractor
        self.latent = latent
        self.head = head
        if isinstance(log_std, nn.Parameter):
            self.log_std_param = log_std
            self.log_std_net = None
        else:
            self.log_std_param = None
            self.log_std_net = log_std
        self.normalize_images = normalize_images

    @property
    def discrete(self) -> bool:
        return isinstance(self.action_space, gym.spaces.Discrete)

    def forward(self, obs: Obs) -> th.Tensor | tuple[th.Tensor, th.Tensor]:
        """Logits ``(B, A)``, or the pre-tanh mean and log-std ``(B, D)`` each."""
        features = self.features_extractor(preprocess_obs(obs, self.observation_space, self.normalize_images))
        latent = self.latent(features)
        out = self.head(latent)
        if self.discrete:
            return out
        if self.log_std_net is not None:
            log_std = th.clamp(self.log_std_net(latent), LOG_STD_MIN, LOG_STD_MAX)  # as SB3's SAC actor
        else:
            log_std = self.log_std_param.expand_as(out)  # type: ignore[union-attr]
        return out, log_std


def _tensor_bytes(t: th.Tensor) -> bytes:
    return t.detach().cpu().contiguous().reshape(-1).view(th.uint8).numpy().tobytes()


def _content_hash(header: dict[str, Any], tensors: dict[str, th.Tensor]) -> str:
    """SHA-256 of the header (without its hash) and of every tensor's name, dtype, shape and bytes."""
    h = hashlib.sha256()
    h.update(json.dumps({k: v for k, v in header.items() if k != "sha256"}, sort_keys=True).encode())
    for name in sorted(tensors):
        t = tensors[name]
        h.update(json.dumps([name, str(t.dtype), list(t.shape)]).encode())
        h.update(_tensor_bytes(t))
    return h.hexdigest()


def _log_std_data(actor: InnerActor) -> dict[str, Any] | None:
    if actor.log_std_param is not None:
        return {"parameter": list(actor.log_std_param.shape)}
    if actor.log_std_net is not None:
        return {"module": module_to_data(actor.log_std_net)}
    return None


def save_artifact(artifact: dict[str, Any], path: str | Path) -> Path:
    """Write ``artifact`` (as :func:`kgrl.policies.export.export_agent` makes it) to a ``.kgrl`` file:
    safetensors holding the actor's parameters and the keys, its header the JSON description.

    :raises ConfigError: if ``path`` does not end in ``.kgrl``, or the actor holds a layer kgrl cannot
        write as data.
    """
    path = Path(path)
    if path.suffix != ARTIFACT_SUFFIX:
        raise ConfigError(f"a knowledge artifact's file name ends in {ARTIFACT_SUFFIX}, got '{path}'")
    actor: InnerActor = artifact["actor"]
    key_names = list(artifact.get("keys", {}))
    try:
        header: dict[str, Any] = {
            "format": ARTIFACT_FORMAT,
            "name": str(artifact["name"]),
            "kgrl_version": __version__,
            "source": artifact.get("source", {}),
            "observation_space": space_to_data(actor.observation_space),
            "action_space": space_to_data(actor.action_space),
            "actor": {
                "features_extractor": module_to_data(actor.features_extractor),
                "latent": module_to_data(actor.latent),
                "head": module_to_data(actor.head),
                "log_std": _log_std_data(actor),
                "normalize_images": bool(actor.normalize_images),
            },
            "keys": key_names,
        }
    except DescriptionError as e:
        raise ConfigError(f"cannot export this agent as knowledge: {e}") from e
    tensors = {f"actor.{k}": v.detach().cpu().contiguous().clone() for k, v in actor.state_dict().items()}
    tensors.update(
        {f"key.{i}": artifact["keys"][n].detach().cpu().contiguous().clone() for i, n in enumerate(key_names)}
    )
    header["sha256"] = _content_hash(header, tensors)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.unlink(missing_ok=True)  # a link planted there goes, not its target: save_file opens the name as it is
    save_file(tensors, str(tmp), metadata={_HEADER: json.dumps(header)})
    tmp.replace(path)
    return path


def _refuse(path: Path, why: str) -> KnowledgeNotFoundError:
    why = " ".join(why.split())  # one line, whatever the file or torch's message holds
    return KnowledgeNotFoundError(f"knowledge '{path}' is not a readable kgrl artifact ({why}); export it again")


# safetensors refuses a header over 100 MB (its own bound); kgrl's headers are a few KB.
_MAX_HEADER = 100_000_000


def file_format(path: str | Path) -> str:
    """What ``path`` is, by its content: ``"safetensors"`` (an 8-byte little-endian header length, then
    a JSON object that fits in the file), ``"zip"`` (a zip's signature, as ``torch.save`` writes),
    ``"pickle"`` (a pickle's protocol opcode, where neither fits) or ``"unknown"``.

    One byte is not enough: a safetensors header's length is a multiple of 8, and its low byte is
    ``0x80``, a pickle's first byte, once in 32.
    """
    with open(path, "rb") as f:
        head = f.read(9)
        size = os.fstat(f.fileno()).st_size
    if len(head) == 9:
        n = int.from_bytes(head[:8], "little")
        if n <= min(_MAX_HEADER, size - 8) and head[8:9] == b"{":
            return "safetensors"
    if head[:4] == b"PK\x03\x04":
        return "zip"
    if head[:1] == b"\x80":
        return "pickle"
    return "unknown"


def is_pickle_artifact(path: str | Path) -> bool:
    """Whether ``path`` is a ``torch.save`` file (a zip archive, or a bare pickle): the format kgrl wrote
    before its artifacts held data only."""
    return file_format(path) in ("zip", "pickle")


def load_artifact(path: str | Path) -> dict[str, Any]:
    """Read a ``.kgrl`` file: its tensors with safetensors, its layers rebuilt from their description.

    Nothing in the file is unpickled or imported: a file that is not this format is refused.

    :return: ``name``, ``actor`` (an :class:`InnerActor` on the CPU, in eval mode), ``keys`` (by name),
        ``observation_space``, ``action_space``, ``source``, ``kgrl_version`` and ``sha256``.
    :raises KnowledgeNotFoundError: if the file is missing, damaged, of the older pickle format (the
        message says how to convert it) or of a format this kgrl does not read.
    """
    path = Path(path)
    if not path.is_file():
        where = "" if path.is_absolute() else f" (relative to the current directory, {Path.cwd()})"
        raise KnowledgeNotFoundError(
            f"knowledge '{path}': no such file{where}; export one with `kgrl knowledge export RUN_DIR --name NAME`, "
            "or run from the directory the path was given in"
        )
    if is_pickle_artifact(path):
        raise KnowledgeNotFoundError(
            f"knowledge '{path}' is a kgrl artifact in the older pickle format, which kgrl does not open (reading it "
            f"would run any code it carries); if you trust it, convert it with "
            f"`kgrl knowledge convert {path} --out {path.with_name(path.stem + '-v2.kgrl')}`"
        )
    try:
        with safe_open(str(path), framework="pt", device="cpu") as f:
            meta = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 (safe_open has no __iter__)
        header = json.loads(meta[_HEADER])
    except Exception as e:  # safetensors raises its own kinds for a damaged or foreign file
        raise _refuse(path, f"{type(e).__name__}: {str(e)[:200]}") from e
    if not isinstance(header, dict) or header.get("format") != ARTIFACT_FORMAT:
        found = header.get("format") if isinstance(header, dict) else None
        raise KnowledgeNotFoundError(
            f"knowledge '{path}' is a kgrl artifact of format {found}, which this kgrl {__version__} (format "
            f"{ARTIFACT_FORMAT}) does not read; export it again with this kgrl"
        )
    if header.get("sha256") != _content_hash(header, tensors):
        raise _refuse(path, "its content does not match the hash it records: it was changed or damaged")
    # A NaN or infinite number would reach the policy's sampling as NaN probabilities, mid-training.
    bad = [n for n, t in tensors.items() if t.is_floating_point() and not bool(th.isfinite(t).all())]
    if bad:
        raise _refuse(path, f"its tensor {bad[0]} holds NaN or infinite numbers")
    huge = [n for n, t in tensors.items() if n.startswith("key.") and t.numel() and float(t.abs().max()) > MAX_KEY]
    if huge:
        raise _refuse(path, f"its knowledge key {huge[0]} holds numbers larger than {MAX_KEY:g}, which no agent learns")
    try:
        actor = _actor_from(header, tensors)
        keys = {str(n): tensors[f"key.{i}"] for i, n in enumerate(header["keys"])}
    except (DescriptionError, KeyError, TypeError, ValueError, RuntimeError, RecursionError) as e:
        raise _refuse(path, f"{type(e).__name__}: {str(e)[:200]}") from e
    return {
        "kgrl_artifact": ARTIFACT_FORMAT,
        "name": str(header.get("name", path.stem)),
        "actor": actor,
        "keys": keys,
        "observation_space": actor.observation_space,
        "action_space": actor.action_space,
        "source": header.get("source") if isinstance(header.get("source"), dict) else {},
        "kgrl_version": header.get("kgrl_version"),
        "sha256": header["sha256"],
    }


def _actor_from(header: dict[str, Any], tensors: dict[str, th.Tensor]) -> InnerActor:
    observation_space = space_from_data(header["observation_space"])
    action_space = space_from_data(header["action_space"])
    arch = header["actor"]
    log_std_data = arch["log_std"]
    # Built on the "meta" device, the layers allocate nothing whatever sizes the header declares; the file's
    # own tensors then take their places, and a declared size that differs from its tensor's is refused by
    # load_state_dict's shape check. So a file never makes its reader allocate more than its tensors.
    with th.random.fork_rng(devices=[]), th.device("meta"):  # the fork: no change to what a seeded run draws
        log_std: nn.Module | nn.Parameter | None = None
        if log_std_data is not None and "parameter" in log_std_data:
            shape = log_std_data["parameter"]
            if not isinstance(shape, list) or not all(isinstance(n, int) and 0 < n <= 2**24 for n in shape):
                raise DescriptionError(f"a log-std of shape {str(shape)[:60]} is not one kgrl writes")
            log_std = nn.Parameter(th.zeros(*shape))
        elif log_std_data is not None:
            log_std = module_from_data(log_std_data["module"])
        actor = InnerActor(
            observation_space,
            action_space,
            module_from_data(arch["features_extractor"], observation_space),
            module_from_data(arch["latent"]),
            module_from_data(arch["head"]),
            log_std,
            bool(arch["normalize_images"]),
        )
    state = {k[len("actor.") :]: v for k, v in tensors.items() if k.startswith("actor.")}
    actor.load_state_dict(state, strict=True, assign=True)  # assign: the saved dtypes, as they are
    left = [n for n, t in [*actor.named_parameters(), *actor.named_buffers()] if t.is_meta]
    if left:
        raise DescriptionError(f"the file holds no tensor for {', '.join(left[:3])}")
    actor.eval()
    for p in actor.parameters():
        p.requires_grad_(False)
    return actor


def convert_pickle_artifact(old: str | Path, new: str | Path) -> Path:
    """Rewrite an artifact of the older pickle format in this one (``kgrl knowledge convert``).

    This unpickles ``old``, which runs any code the file carries: convert only files you trust.

    :raises KnowledgeNotFoundError: if ``old`` is missing or not such an artifact.
    """
    old = Path(old)
    if not old.is_file():
        raise KnowledgeNotFoundError(f"knowledge '{old}': no such file; give the path of the artifact to convert")
    if not is_pickle_artifact(old):
        raise KnowledgeNotFoundError(f"'{old}' is not a pickle-format kgrl artifact: there is nothing to convert")
    try:
        art = th.load(old, map_location="cpu", weights_only=False)
    except Exception as e:  # torch raises many kinds for a damaged or foreign file
        raise KnowledgeNotFoundError(
            f"'{old}' cannot be read as a pickle-format artifact ({type(e).__name__}: {e})"
        ) from e
    if not isinstance(art, dict) or art.get("kgrl_artifact") != 1 or not isinstance(art.get("actor"), InnerActor):
        raise KnowledgeNotFoundError(f"'{old}' is not a kgrl artifact of the pickle format (format 1)")
    return save_artifact(art, new)


def artifact_knowledge(spec: str) -> Knowledge:
    """The knowledge an artifact file gives, named ``spec``."""
    art = load_artifact(spec)
    actor: InnerActor = art["actor"]
    space = actor.action_space
    source = art.get("source", {})
    where = f" ({source['env']}, {source['frames']} frames)" if "env" in source else ""
    description = f"exported agent '{art['name']}'{where}"

    def on(obs: Obs) -> InnerActor:
        device = (next(iter(obs.values())) if isinstance(obs, dict) else obs).device
        return actor.to(device)

    if isinstance(space, gym.spaces.Discrete):

        def probs(obs: Obs) -> th.Tensor:
            with th.no_grad():
                return F.softmax(on(obs)(obs), dim=-1)

        fn: Any = probs
        kind, sizes = "probs", {"n_actions": int(space.n)}
    else:
        low = th.as_tensor(np.asarray(space.low), dtype=th.float32)
        span = th.as_tensor(np.asarray(space.high), dtype=th.float32) - low

        def gaussian(obs: Obs) -> tuple[th.Tensor, th.Tensor]:
            with th.no_grad():
                mean, log_std = on(obs)(obs)
                squashed = th.tanh(mean)  # the inner actor's actions are tanh-squashed, then rescaled
                return low.to(mean.device) + (squashed + 1) * 0.5 * span.to(mean.device), log_std

        fn, kind, sizes = gaussian, "gaussian", {"action_dim": int(space.shape[0])}
    return Knowledge(
        spec,
        fn,
        kind,
        description=description,
        observation_space=art["observation_space"],
        carried_keys=dict(art.get("keys", {})),
        **sizes,
    )


def is_artifact_spec(spec: str) -> bool:
    return spec.endswith(ARTIFACT_SUFFIX)


__all__ = [
    "ARTIFACT_FORMAT",
    "ARTIFACT_SUFFIX",
    "InnerActor",
    "artifact_knowledge",
    "convert_pickle_artifact",
    "is_artifact_spec",
    "is_pickle_artifact",
    "load_artifact",
    "save_artifact",
]
