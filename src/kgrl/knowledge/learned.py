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

The file is a ``torch.save`` pickle: load only artifacts you trust, as with SB3 model files.

This module holds what an artifact is (:class:`InnerActor`, the format) and reads and writes the files;
taking the inner actor out of a trained SB3 model needs the KGRL policies, so it sits above them, in
:mod:`kgrl.policies.export`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.sac.policies import LOG_STD_MAX, LOG_STD_MIN
from torch import nn
from torch.nn import functional as F

from kgrl.errors import ConfigError, KnowledgeNotFoundError
from kgrl.knowledge.base import Knowledge, Obs

ARTIFACT_SUFFIX = ".kgrl"
# The artifact's layout (the dict keys :func:`load_artifact` reads); a reader refuses any other.
ARTIFACT_FORMAT = 1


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


def save_artifact(artifact: dict[str, Any], path: str | Path) -> Path:
    path = Path(path)
    if path.suffix != ARTIFACT_SUFFIX:
        raise ConfigError(f"a knowledge artifact's file name ends in {ARTIFACT_SUFFIX}, got '{path}'")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    th.save(artifact, tmp)
    tmp.replace(path)
    return path


def load_artifact(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        where = "" if path.is_absolute() else f" (relative to the current directory, {Path.cwd()})"
        raise KnowledgeNotFoundError(
            f"knowledge '{path}': no such file{where}; export one with `kgrl knowledge export RUN_DIR --name NAME`, "
            "or run from the directory the path was given in"
        )
    try:
        art = th.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # torch raises many kinds for a damaged or foreign file
        raise KnowledgeNotFoundError(
            f"knowledge '{path}' is not a readable kgrl artifact ({type(e).__name__}: {e}); export it again"
        ) from e
    if not isinstance(art, dict) or art.get("kgrl_artifact") != ARTIFACT_FORMAT or "actor" not in art:
        raise KnowledgeNotFoundError(
            f"knowledge '{path}' is not a kgrl artifact of format {ARTIFACT_FORMAT}; export it again with this kgrl"
        )
    return art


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
    "is_artifact_spec",
    "load_artifact",
    "save_artifact",
]
