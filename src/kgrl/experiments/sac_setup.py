"""SAC keyword arguments from YAML-friendly settings (presets, config files).

YAML cannot name a Python class, so the presets say ``replay_buffer_class: her``; this module turns
that into SB3's ``HerReplayBuffer`` with the paper's relabelling (A.2.5 follows SB3: ``future``
strategy, 4 sampled goals per transition), and only where the environment has a goal dict.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer

from kgrl.errors import ConfigError

HER_DEFAULTS: dict[str, Any] = {"n_sampled_goal": 4, "goal_selection_strategy": "future"}
GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")
BUFFERS: dict[str, type[ReplayBuffer] | None] = {
    "her": HerReplayBuffer,
    "default": None,  # SB3 picks ReplayBuffer or DictReplayBuffer by observation space
    "replay": ReplayBuffer,
    "dict": DictReplayBuffer,
}


def is_goal_env(observation_space: gym.Space) -> bool:
    """Whether the observation is a goal dict (``observation``, ``achieved_goal``, ``desired_goal``)."""
    return isinstance(observation_space, gym.spaces.Dict) and all(k in observation_space.spaces for k in GOAL_KEYS)


def sac_algo_kwargs(algo_kwargs: dict[str, Any], env: Any) -> dict[str, Any]:
    """SB3 ``SAC`` kwargs from the config's ``algo_kwargs``.

    ``replay_buffer_class`` may be a name: ``her`` (``HerReplayBuffer``; on an env without a goal
    dict it falls back to SB3's default buffer, so one preset serves goal and plain envs),
    ``default``, ``replay`` or ``dict``. HER's ``replay_buffer_kwargs`` default to
    ``n_sampled_goal: 4, goal_selection_strategy: future``; the config may override either.

    :param algo_kwargs: the config's ``algo_kwargs`` (not modified).
    :param env: the (vectorised) training env; only its observation space is read.
    :return: kwargs for ``stable_baselines3.SAC``.
    """
    out = dict(algo_kwargs)
    buffer = out.get("replay_buffer_class")
    if isinstance(buffer, str):
        name = buffer.lower()
        if name not in BUFFERS:
            raise ConfigError(f"algo_kwargs.replay_buffer_class must be one of {', '.join(BUFFERS)}, got '{buffer}'")
        buffer = BUFFERS[name]
    buffer_kwargs = dict(out.get("replay_buffer_kwargs") or {})
    if buffer is HerReplayBuffer:
        if is_goal_env(env.observation_space):
            buffer_kwargs = {**HER_DEFAULTS, **buffer_kwargs}
        else:
            # HER relabels goals; without a goal dict there is nothing to relabel.
            buffer, buffer_kwargs = None, {}
    if buffer is None:
        out.pop("replay_buffer_class", None)
        out.pop("replay_buffer_kwargs", None)
    else:
        out["replay_buffer_class"] = buffer
        out["replay_buffer_kwargs"] = buffer_kwargs
    return out
