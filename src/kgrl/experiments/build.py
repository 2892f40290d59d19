"""From a configuration to a model: the env, the policy and algorithm classes, their keyword arguments.

What a run's :class:`~kgrl.experiments.config.RunConfig` turns into. Training
(:mod:`kgrl.experiments.runner`) and inspecting a run (:mod:`kgrl.experiments.inspect`) both build
from here; nothing here reads or writes a run directory.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm

from kgrl import algos
from kgrl.budget import max_frames
from kgrl.envs import EnvSpec, make_env
from kgrl.errors import ConfigError, KgrlError, ObservationSpaceError
from kgrl.experiments.config import RunConfig
from kgrl.experiments.methods import method_of
from kgrl.knowledge.base import Knowledge, evaluate_knowledge, space_shapes
from kgrl.knowledge.regulations import allowed_actions, resolve_regulations
from kgrl.knowledge.resolve import resolve
from kgrl.policies import policy_knowledge, policy_regulations
from kgrl.policies.core import action_size

EVAL_SEED_OFFSET = 10_000  # evaluation envs never share seeds with training envs
CURVE_SEED_OFFSET = 30_000  # the evaluations during training (--eval-every): seeds of their own too


def set_threads(threads: int) -> None:
    """Torch intra-op threads (0: torch's default). With envs stepping in the same process and nets this
    small, each op is too short to split: extra threads mostly wait for each other."""
    if threads > 0:
        th.set_num_threads(threads)


def env_spec(cfg: RunConfig, env_id: str | None = None) -> EnvSpec:
    """The env ``cfg`` trains on (or ``env_id`` with ``cfg``'s env settings)."""
    return cfg.env_spec(env_id)


def training_env_spec(cfg: RunConfig) -> EnvSpec:
    """The env ``cfg`` trains on: :func:`env_spec`'s, with what the method adds (JSRL's guide)."""
    return method_of(cfg).training_env(cfg, env_spec(cfg))


def policy_kwargs_for(cfg: RunConfig, observation_space: gym.Space) -> dict[str, Any]:
    """SB3 policy kwargs from the config: activation names to classes, the right extractor (the method's)."""
    return method_of(cfg).policy_kwargs(cfg, observation_space)


def policy_class_for(cfg: RunConfig, observation_space: gym.Space) -> Any:
    """The policy class for the config (or SB3's name for one of its own): the method's."""
    return method_of(cfg).policy_class(cfg, observation_space)


def algo_kwargs_for(cfg: RunConfig, env: Any) -> dict[str, Any]:
    """SB3 algorithm kwargs from the config (for SAC, buffer names become SB3's classes; for rl+bc, the
    knowledge to clone and its settings): the method's."""
    return method_of(cfg).algo_kwargs(cfg, env)


def resume_kwargs(cfg: RunConfig) -> dict[str, Any]:
    """What loading a checkpoint of ``cfg`` must be given again, since SB3 does not save it with the model
    (SAC-BC's demonstration env and cache); nothing for most methods."""
    return method_of(cfg).resume_kwargs(cfg)


def uses_inner_sac(cfg: RunConfig) -> bool:
    """Whether the run trains SAC-KGRL's inner policy apart too (``inner_sac``; plain SAC has no inner policy)."""
    return method_of(cfg).uses_inner_sac(cfg)


def algo_class_for(cfg: RunConfig) -> type[BaseAlgorithm]:
    """The algorithm class for the config (one of :data:`kgrl.algos.ALGORITHMS`): SB3's algorithm for plain
    RL and the fusion baselines, or kgrl's subclass for the method (``KnowledgeOnlyAgent``, ``KGRLPPO``,
    ``InnerPolicySAC``, ``PPOBC``, ``A2CBC``, ``SACBC``)."""
    return method_of(cfg).algorithm(cfg)


def check_algo_fits(cfg: RunConfig, action_space: gym.Space) -> None:
    """Raise :class:`ConfigError` where the config's algorithm or method cannot act in ``action_space``."""
    if cfg.algo == "sac" and not isinstance(action_space, gym.spaces.Box):
        raise ConfigError(
            f"SAC needs continuous (Box) actions but '{cfg.env}' has {action_space}; use --algo ppo or a2c"
        )
    method_of(cfg).check_actions(cfg.env, action_space)


def build_model(cfg: RunConfig, env: Any, tensorboard_log: str | None = None) -> BaseAlgorithm:
    """An SB3 model for the config (PPO/A2C with the KGRL policy, or SAC with HER on dict envs, or one
    of the baselines' algorithms and policies)."""
    if method_of(cfg).uses_knowledge:
        resolve(cfg.knowledge)  # unknown names fail here, before any env work
    resolve_regulations(cfg.regulations)
    check_algo_fits(cfg, env.action_space)
    algo_kwargs = algo_kwargs_for(cfg, env)
    cap = max_frames()
    if cap is not None and algo_kwargs.get("buffer_size", 0) > cap:
        # A capped training never fills more than the cap's transitions: a larger replay buffer would
        # only cost its allocation (SB3's HER buffer builds a Python object per slot).
        algo_kwargs["buffer_size"] = cap
    return algo_class_for(cfg)(
        policy_class_for(cfg, env.observation_space),
        env,
        policy_kwargs=policy_kwargs_for(cfg, env.observation_space),
        seed=cfg.seed,
        device=cfg.compute.device,
        tensorboard_log=tensorboard_log,
        verbose=0,
        **algo_kwargs,
    )


def model_knowledge(model: BaseAlgorithm) -> list[Knowledge]:
    """The knowledge a model calls while it trains or acts: its policy's, or (rl+bc) its algorithm's."""
    if isinstance(model, algos.KnowledgeCloning):
        return [model.cloned_knowledge]
    return policy_knowledge(model.policy)


def check_knowledge_fits(model: BaseAlgorithm, cfg: RunConfig) -> None:
    """Call the model's knowledge and regulations once on a real observation of the env (a probe env of its
    own, so the training env's episodes are untouched); raise :class:`ObservationSpaceError` if they cannot
    read it."""
    knowledge = model_knowledge(model)
    regulations = policy_regulations(model.policy)
    if not knowledge and not regulations:
        return
    n_actions, action_dim = action_size(model.action_space)
    size = n_actions if n_actions is not None else action_dim
    probe = make_env(env_spec(cfg), n_envs=1, seed=cfg.seed + EVAL_SEED_OFFSET)
    try:
        obs, _ = model.policy.obs_to_tensor(probe.reset())
        with th.no_grad():
            evaluate_knowledge(knowledge, obs, size)
            if regulations:
                allowed_actions(regulations, obs, size)
    except KgrlError as e:
        shape = space_shapes(probe.observation_space)
        raise ObservationSpaceError(
            f"the knowledge cannot act on {cfg.env}, whose observations are {shape}: {e}"
        ) from e
    finally:
        probe.close()


def eval_deterministic(cfg: RunConfig) -> bool:
    """Greedy evaluation unless the config says otherwise (SB3's ``evaluate_policy`` default). The MiniGrid
    presets say otherwise: sampled, as rl-starter-files evaluates."""
    return True if cfg.evaluation.deterministic_eval is None else cfg.evaluation.deterministic_eval


def check_observation_space(trained: gym.Space, env_space: gym.Space, trained_env: str, env_id: str) -> None:
    """Raise :class:`ObservationSpaceError` if a model trained on ``trained`` cannot read ``env_space``."""
    mine, theirs = space_shapes(trained), space_shapes(env_space)
    if mine != theirs or type(trained) is not type(env_space):
        hint = (
            " (FetchReachModified-v4 is Reach with PickAndPlace's 25-dim layout, for transfer between the two)"
            if "Fetch" in trained_env and "Fetch" in env_id
            else ""
        )
        raise ObservationSpaceError(
            f"the model was trained on {trained_env}, whose observations are {mine}, but {env_id} gives "
            f"{theirs}; evaluate it on an env with the same observation layout{hint}"
        )
