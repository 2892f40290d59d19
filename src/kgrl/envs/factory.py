"""Build single and vectorised environments for any Gymnasium id.

- ``MiniGrid-*``: MiniGrid's egocentric partial view (default 7x7, as the authors' code; the paper's
  text says 5x5, so the size is an option) as a channel-first ``uint8`` image of object / colour /
  state indices, ``(3, V, V)`` (:class:`ImageIndexObs`). The mission string and direction are dropped.
- ``Fetch*`` (Gymnasium-Robotics, MuJoCo): the dict observation, with an optional goal-range scale
  (paper Figure 7) and kgrl's *modified Reach* (A.2.1), id ``FetchReachModified-v4``.
- Anything else registered with Gymnasium: as it is, wrapped in a ``Monitor``.

Vectorised envs: ``DummyVecEnv`` (``"dummy"``, every env in this process), SB3's ``SubprocVecEnv``
(``"subproc"``, a process per env), :class:`~kgrl.envs.shm_vec_env.SharedMemoryVecEnv` (``"shm"``, a
slice of the envs per CPU core, this process stepping one, worker processes the others, observations in
shared memory; the same trajectories as ``DummyVecEnv``), ``"shm_pipelined"`` (the same with every slice in a
worker, for double-buffered rollouts: :mod:`kgrl.algos.pipelined`), or ``"auto"`` (``kgrl train``'s default):
``shm`` for 8 envs or more where this process may use 2 cores or more, else ``dummy`` (and ``dummy`` under
``KGRL_MAX_FRAMES``).
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib
import os
import signal
import threading
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

from kgrl.budget import max_frames
from kgrl.envs.guide import GuidePrefix
from kgrl.envs.shm_vec_env import PipelinedSharedMemoryVecEnv, SharedMemoryVecEnv, available_cpus
from kgrl.errors import EnvNotFoundError

VEC_ENVS = {
    "dummy": DummyVecEnv,
    "subproc": SubprocVecEnv,
    "shm": SharedMemoryVecEnv,
    "shm_pipelined": PipelinedSharedMemoryVecEnv,
}
AUTO_SHM_MIN_ENVS = 8  # below, a step's slices are small and the messages cost more than they save


_cpus_per_run: int | None = None  # set_cpus_per_run's


def set_cpus_per_run(cpus: int | None) -> None:
    """The cores one run may use where this process runs several side by side (a sweep's worker: one
    cell per core, so ``"auto"`` is ``"dummy"`` there); None: every core this process may use."""
    global _cpus_per_run
    _cpus_per_run = cpus


def usable_cpus() -> int:
    return _cpus_per_run if _cpus_per_run is not None else available_cpus()


def resolve_vec_env(vec_env: str, n_envs: int) -> str:
    """The vec env ``vec_env`` names; ``"auto"``: ``"shm"`` for ``AUTO_SHM_MIN_ENVS`` envs or more on 2
    usable cores or more (POSIX) and no ``KGRL_MAX_FRAMES`` cap, else ``"dummy"``."""
    if vec_env == "auto":
        # Under KGRL_MAX_FRAMES a run trains a rollout or two: starting the workers (each imports torch and
        # kgrl) costs more than stepping its envs in this process, and the trajectories are the same.
        parallel = n_envs >= AUTO_SHM_MIN_ENVS and usable_cpus() >= 2 and os.name == "posix"
        return "shm" if parallel and max_frames() is None else "dummy"
    if vec_env not in VEC_ENVS:
        raise ValueError(f"vec_env must be 'auto' or one of {', '.join(map(repr, VEC_ENVS))}, got {vec_env!r}")
    return vec_env


MODIFIED_REACH = "FetchReachModified-v4"
_MODIFIED_REACH_BASE = "FetchReach-v4"


def is_minigrid(env_id: str) -> bool:
    return env_id.startswith("MiniGrid-") or env_id.startswith("BabyAI-")


def is_fetch(env_id: str) -> bool:
    return env_id.startswith("Fetch")


@dataclasses.dataclass(frozen=True)
class EnvSpec:
    """Everything needed to rebuild an environment, as recorded in a run's config.

    :param env_id: Gymnasium id (``MiniGrid-*``, ``Fetch*``, ``FetchReachModified-v4`` or any other).
    :param view_size: MiniGrid only: side of the agent's square view (odd, >= 3).
    :param goal_scale: Fetch only: multiplies the goal sampling range (paper Figure 7).
    :param max_episode_steps: override the time limit (None: the env's own).
    :param time_feature: append the remaining time of the episode (:class:`TimeFeature`).
    :param guide: knowledge names: each episode opens with the guide's steps, inside ``reset()``
        (:class:`~kgrl.envs.guide.GuidePrefix`, Jump-Start RL's training env; its horizon starts at 0).
    """

    env_id: str
    view_size: int = 7
    goal_scale: float = 1.0
    max_episode_steps: int | None = None
    time_feature: bool = False
    guide: tuple[str, ...] = ()


class ImageIndexObs(gym.ObservationWrapper):
    """MiniGrid's ``image`` as a channel-first ``uint8`` array ``(3, V, V)`` of raw indices.

    Channel-first so that SB3 neither transposes it (``VecTransposeImage``) nor guesses its layout;
    policies built by kgrl pass ``normalize_images=False`` so that the network, like the rules, reads
    indices rather than indices divided by 255.
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        image = env.observation_space["image"]
        w, h, c = image.shape
        self.observation_space = gym.spaces.Box(0, 255, (c, w, h), dtype=np.uint8)

    def observation(self, observation: dict[str, Any]) -> np.ndarray:
        return np.ascontiguousarray(np.transpose(observation["image"], (2, 0, 1)))


class ModifiedReachObs(gym.ObservationWrapper):
    """Reach with PickAndPlace's 25-dim observation layout (paper A.2.1).

    Reach's ``[grip_pos(3), fingers(2), grip_velp(3), finger_vel(2)]`` is spread into PickAndPlace's
    ``[grip_pos, object_pos, object_rel_pos, fingers, object_rot, object_velp, object_velr, grip_velp,
    finger_vel]`` with every object entry zero: the object is "in hand", so policies and rules
    trained on PickAndPlace transfer (Table 3).
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        spaces = dict(env.observation_space.spaces)
        spaces["observation"] = gym.spaces.Box(-np.inf, np.inf, (25,), dtype=np.float64)
        self.observation_space = gym.spaces.Dict(spaces)

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        o = observation["observation"]
        full = np.zeros(25, dtype=o.dtype)
        full[0:3] = o[0:3]
        full[9:11] = o[3:5]
        full[20:23] = o[5:8]
        full[23:25] = o[8:10]
        return {**observation, "observation": full}


def _import_robotics() -> Any:
    """Import gymnasium-robotics without its import-time notice about the Adroit hand envs' rewards.

    The package prints that notice (from ``farama_notifications``) on every import, and kgrl uses only its
    Fetch envs, so on every Fetch command it reads as a problem with them. Only that notice is held back
    while the package imports; any other notice it has for its version still prints.
    """
    try:
        from farama_notifications import notifications
    except ImportError:
        notifications = {}
    entry = notifications.get("gymnasium_robotics", {})
    held = {version: text for version, text in entry.items() if "Adroit" in text}
    for version in held:
        del entry[version]
    try:
        return importlib.import_module("gymnasium_robotics")
    finally:
        entry.update(held)


def _import_env_package(env_id: str) -> None:
    if is_minigrid(env_id):
        importlib.import_module("minigrid")
    elif is_fetch(env_id):
        try:
            robotics = _import_robotics()
        except ImportError as e:
            raise EnvNotFoundError(
                f"env '{env_id}' needs gymnasium-robotics and mujoco<3.12: pip install 'kgrl[robotics]'"
            ) from e
        gym.register_envs(robotics)
    elif ":" in env_id:  # "module:EnvId", as gym.make accepts
        pass


def check_env_id(env_id: str) -> None:
    """Raise :class:`EnvNotFoundError` (with close matches) if Gymnasium does not know ``env_id``."""
    _import_env_package(env_id)
    base = _MODIFIED_REACH_BASE if env_id == MODIFIED_REACH else env_id
    if ":" in base:
        module, _, base = base.partition(":")
        try:
            importlib.import_module(module)
        except ImportError as e:
            raise EnvNotFoundError(f"env '{env_id}': cannot import module '{module}' ({e})") from e
    if base not in gym.registry:
        close = difflib.get_close_matches(base, [*gym.registry, MODIFIED_REACH], n=3, cutoff=0.6)
        hint = f"; did you mean {', '.join(close)}?" if close else "; see `gymnasium.pprint_registry()`"
        raise EnvNotFoundError(f"unknown env '{env_id}'{hint}")


class TimeFeature(gym.Wrapper):
    """The observation with one more entry, the episode's remaining time ``1 - t / T`` (``T``: the time limit),
    last in the vector (for a dict observation, last in its ``observation`` entry).

    The authors' Fetch configs wrap every env so (sb3-contrib's ``TimeFeatureWrapper``): without it, a state
    near the time limit looks like one at the start, though its value is not the same. Being last, it moves
    no index the rules read.
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        limit = env.spec.max_episode_steps if env.spec is not None else None
        if not limit:
            raise ValueError(f"time_feature needs an env with a time limit; '{env.spec and env.spec.id}' has none")
        self._limit, self._t = int(limit), 0
        space = env.observation_space
        inner = space["observation"] if isinstance(space, gym.spaces.Dict) else space
        if not isinstance(inner, gym.spaces.Box) or len(inner.shape) != 1:
            raise ValueError(f"time_feature appends to a flat Box observation, got {inner}")
        wider = gym.spaces.Box(
            np.append(inner.low, 0.0).astype(inner.dtype),
            np.append(inner.high, 1.0).astype(inner.dtype),
            dtype=inner.dtype,
        )
        if isinstance(space, gym.spaces.Dict):
            self.observation_space = gym.spaces.Dict({**space.spaces, "observation": wider})
        else:
            self.observation_space = wider

    def _with_time(self, obs: Any) -> Any:
        feature = 1.0 - self._t / self._limit
        if isinstance(obs, dict):
            return {**obs, "observation": np.append(obs["observation"], feature).astype(obs["observation"].dtype)}
        return np.append(obs, feature).astype(obs.dtype)

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self._t = 0
        obs, info = self.env.reset(**kwargs)
        return self._with_time(obs), info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        self._t += 1
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._with_time(obs), reward, terminated, truncated, info


def make_single_env(spec: EnvSpec | str, render_mode: str | None = None) -> gym.Env:
    """One environment, wrapped as kgrl's policies and rules expect."""
    spec = EnvSpec(spec) if isinstance(spec, str) else spec
    env = _make_single_env(spec, render_mode)
    env = TimeFeature(env) if spec.time_feature else env
    return GuidePrefix(env, spec.guide) if spec.guide else env


def _make_single_env(spec: EnvSpec, render_mode: str | None) -> gym.Env:
    check_env_id(spec.env_id)
    kwargs: dict[str, Any] = {"render_mode": render_mode}
    if spec.max_episode_steps is not None:
        kwargs["max_episode_steps"] = spec.max_episode_steps
    if is_minigrid(spec.env_id):
        if spec.view_size < 3 or spec.view_size % 2 == 0:
            raise ValueError(f"MiniGrid view_size must be odd and >= 3, got {spec.view_size}")
        env = gym.make(spec.env_id, agent_view_size=spec.view_size, **kwargs)
        return ImageIndexObs(env)
    if is_fetch(spec.env_id):
        base = _MODIFIED_REACH_BASE if spec.env_id == MODIFIED_REACH else spec.env_id
        env = gym.make(base, **kwargs)
        if spec.goal_scale != 1.0:
            unwrapped = env.unwrapped
            if not hasattr(unwrapped, "target_range"):
                raise ValueError(f"env '{spec.env_id}' has no goal range to scale")
            unwrapped.target_range = unwrapped.target_range * spec.goal_scale
        return ModifiedReachObs(env) if spec.env_id == MODIFIED_REACH else env
    return gym.make(spec.env_id, **kwargs)


def make_env(
    spec: EnvSpec | str,
    n_envs: int = 1,
    seed: int | None = 0,
    *,
    vec_env: str = "dummy",
    monitor_dir: str | None = None,
    render_mode: str | None = None,
) -> VecEnv:
    """A vectorised, monitored env; env ``i`` is seeded ``seed + i``.

    :param vec_env: ``"dummy"`` (default), ``"subproc"``, ``"shm"`` or ``"auto"`` (see the module).
    """
    spec = EnvSpec(spec) if isinstance(spec, str) else spec
    check_env_id(spec.env_id)  # fail here, with a clear message, not inside a worker
    vec_env = resolve_vec_env(vec_env, n_envs)

    def build() -> VecEnv:
        return make_vec_env(
            make_single_env,
            n_envs=n_envs,
            seed=seed,
            env_kwargs={"spec": spec, "render_mode": render_mode},
            monitor_dir=monitor_dir,
            vec_env_cls=VEC_ENVS[vec_env],
        )

    if vec_env != "subproc" or threading.current_thread() is not threading.main_thread():
        return build()
    # Worker processes inherit an ignored SIGINT, so that Ctrl-C in a terminal (sent to the whole process
    # group) reaches only the trainer, which checkpoints and stops them itself.
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        return build()
    finally:
        signal.signal(signal.SIGINT, previous)
