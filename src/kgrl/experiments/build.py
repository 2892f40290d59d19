"""From a configuration to a model: the env, the policy and algorithm classes, their keyword arguments.

What a run's :class:`~kgrl.experiments.config.RunConfig` turns into. Training
(:mod:`kgrl.experiments.runner`) and inspecting a run (:mod:`kgrl.experiments.inspect`) both build
from here; nothing here reads or writes a run directory.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import ActorCriticPolicy, MultiInputActorCriticPolicy
from stable_baselines3.common.torch_layers import CombinedExtractor

from kgrl import algos
from kgrl.envs import EnvSpec, is_minigrid, make_env
from kgrl.errors import ConfigError, KgrlError, ObservationSpaceError
from kgrl.experiments.config import DISCRETE_ONLY_METHODS, RunConfig
from kgrl.experiments.sac_setup import sac_algo_kwargs
from kgrl.knowledge.base import Knowledge, evaluate_knowledge, space_shapes
from kgrl.knowledge.regulations import allowed_actions, resolve_regulations
from kgrl.knowledge.resolve import resolve
from kgrl.nn.extractors import MiniGridCNN
from kgrl.policies import policy_knowledge, policy_regulations
from kgrl.policies.actor_critic import KGRLActorCriticPolicy
from kgrl.policies.core import action_size
from kgrl.policies.fusion import A2TPolicy, KoGuNPolicy
from kgrl.policies.knowledge_only import KnowledgePolicy
from kgrl.policies.sac import KGRLSACPolicy

ACTIVATIONS = {"tanh": th.nn.Tanh, "relu": th.nn.ReLU, "elu": th.nn.ELU, "leaky_relu": th.nn.LeakyReLU}
EVAL_SEED_OFFSET = 10_000  # evaluation envs never share seeds with training envs
CURVE_SEED_OFFSET = 30_000  # the evaluations during training (--eval-every): seeds of their own too
DEMO_SEED = 20_000  # SAC-BC's demonstrations: one env seed for every run, apart from training and evaluation
# ppo_semantics torch_ac as kgrl's PPO options (kgrl.algos.ppo_update); the hyperparameters are the presets'.
TORCH_AC_PPO = {
    "normalize_advantage": False,
    "value_loss": "torch_ac",
    "init": "rl_starter",
    "bootstrap_truncated": False,
}


def set_threads(threads: int) -> None:
    """Torch intra-op threads (0: torch's default). With envs stepping in the same process and nets this
    small, each op is too short to split: extra threads mostly wait for each other."""
    if threads > 0:
        th.set_num_threads(threads)


def env_spec(cfg: RunConfig, env_id: str | None = None) -> EnvSpec:
    return EnvSpec(env_id or cfg.env, view_size=cfg.view_size, goal_scale=cfg.goal_scale, time_feature=cfg.time_feature)


def policy_kwargs_for(cfg: RunConfig, observation_space: gym.Space) -> dict[str, Any]:
    """SB3 policy kwargs from the config: activation names to classes, the right extractor."""
    if cfg.method == "bc":
        return {"knowledge": list(cfg.knowledge)}  # the knowledge is the whole policy
    pk = dict(cfg.policy_kwargs)
    act = pk.get("activation_fn")
    if isinstance(act, str):
        if act not in ACTIVATIONS:
            raise ConfigError(f"activation_fn must be one of {', '.join(ACTIVATIONS)}, got '{act}'")
        pk["activation_fn"] = ACTIVATIONS[act]
    if is_minigrid(cfg.env):
        pk.setdefault("features_extractor_class", MiniGridCNN)
        pk.setdefault("normalize_images", False)  # the CNN, like the rules, reads raw indices
    elif isinstance(observation_space, gym.spaces.Dict) and cfg.algo != "sac":
        pk.setdefault("features_extractor_class", CombinedExtractor)
    if cfg.method != "kgrl":
        for key in KGRLActorCriticPolicy.kgrl_options:  # every KGRL option (SAC's are a subset)
            pk.pop(key, None)
    if cfg.method in ("kgrl", *DISCRETE_ONLY_METHODS):  # rl+bc's knowledge is the algorithm's, not the policy's
        pk["knowledge"] = list(cfg.knowledge)
    if cfg.regulations:
        pk["regulations"] = list(cfg.regulations)
    if cfg.method == "kgrl" and cfg.algo == "sac":
        pk.setdefault("attention_entropy", cfg.attention_entropy)
        pk.setdefault("entropy_of", cfg.entropy_of)
        # The inner entropy counts each knowledge at SAC's target entropy: the policy needs SAC's value.
        pk.setdefault("target_entropy", cfg.algo_kwargs.get("target_entropy", "auto"))
    return pk


def policy_class_for(cfg: RunConfig, observation_space: gym.Space) -> Any:
    """The policy class for the config (or SB3's name for one of its own)."""
    if cfg.method == "bc":
        return KnowledgePolicy
    if cfg.method in DISCRETE_ONLY_METHODS:
        return {"a2t": A2TPolicy, "kogun": KoGuNPolicy}[cfg.method]
    if cfg.algo == "sac":
        return (
            KGRLSACPolicy
            if cfg.method == "kgrl"
            else "MultiInputPolicy"
            if isinstance(observation_space, gym.spaces.Dict)
            else "MlpPolicy"
        )
    if cfg.method == "kgrl":
        return KGRLActorCriticPolicy
    return MultiInputActorCriticPolicy if isinstance(observation_space, gym.spaces.Dict) else ActorCriticPolicy


def demo_cache_path(cfg: RunConfig) -> Path:
    """Where SAC-BC's demonstrations for ``cfg`` are cached: one file per env, knowledge, steps and goal
    scale, shared by every seed."""
    if cfg.demo_cache:
        root = Path(cfg.demo_cache)
    else:
        root = Path(os.environ.get("KGRL_CACHE", Path.home() / ".cache" / "kgrl")) / "demos"
    kg = "+".join(cfg.knowledge) or "none"
    name = f"{cfg.env}_{kg}_{cfg.demo_steps}steps_goal{cfg.goal_scale:g}.npz"
    return root / name.replace("/", "-").replace(":", "-")


def algo_kwargs_for(cfg: RunConfig, env: Any) -> dict[str, Any]:
    """SB3 algorithm kwargs from the config (for SAC, buffer names become SB3's classes; for rl+bc, the
    knowledge to clone and its settings)."""
    if cfg.method == "bc":
        return {}  # KnowledgeOnlyAgent: nothing to set
    kwargs = sac_algo_kwargs(cfg.algo_kwargs, env) if cfg.algo == "sac" else dict(cfg.algo_kwargs)
    if cfg.ppo_semantics == "torch_ac":
        for key, value in TORCH_AC_PPO.items():
            kwargs.setdefault(key, value)
    if cfg.method == "rl+bc":
        kwargs.update(bc_knowledge=list(cfg.knowledge), bc_coef=cfg.bc_coef, **demo_kwargs(cfg))
    if uses_inner_sac(cfg):
        if cfg.handover > 0:
            kwargs["handover_episodes"] = cfg.handover
        if cfg.shared_temperature:
            kwargs["shared_temperature"] = True
    if cfg.compile:
        kwargs["compile_rollouts"] = True
    if cfg.train_threads:
        kwargs["train_threads"] = cfg.train_threads
    return kwargs


def demo_kwargs(cfg: RunConfig) -> dict[str, Any]:
    """SAC-BC's demonstration settings, env and cache: given when a model is built and again when it is
    resumed (the env is not saved with the model); nothing for other methods."""
    if not (cfg.algo == "sac" and cfg.method == "rl+bc"):
        return {}
    return {
        "demo_steps": cfg.demo_steps,
        "demo_batch_size": cfg.demo_batch_size,
        "demo_cache": str(demo_cache_path(cfg)),
        # An env of its own (one seed for every run), not the training env: its episodes stay untouched.
        "demo_env": lambda: make_env(env_spec(cfg), n_envs=1, seed=DEMO_SEED),
    }


def uses_inner_sac(cfg: RunConfig) -> bool:
    """Whether the run trains SAC-KGRL's inner policy apart too (``inner_sac``; plain SAC has no inner policy)."""
    return cfg.algo == "sac" and cfg.method == "kgrl" and cfg.inner_sac


def algo_name(cfg: RunConfig) -> str:
    """The config's key in the algorithm table (:data:`kgrl.algos.ALGORITHMS`): SB3's algorithm for plain
    RL and the fusion baselines, or kgrl's subclass for the method (``bc``, ``ppo_kgrl``, ``sac_inner``,
    ``ppo_bc``, ``a2c_bc``, ``sac_bc``)."""
    if cfg.method == "bc":
        return algos.KnowledgeOnlyAgent.kgrl_algo
    if cfg.method == "rl+bc":
        return f"{cfg.algo}_bc"
    if uses_inner_sac(cfg):
        return algos.InnerPolicySAC.kgrl_algo
    if cfg.method == "kgrl" and cfg.algo == "ppo":
        return algos.KGRLPPO.kgrl_algo  # each knowledge computed once per collected state, not once per epoch
    if cfg.algo == "ppo" and cfg.ppo_semantics != "sb3":
        return algos.KGRLPPO.kgrl_algo  # torch-ac's semantics are its options; without knowledge it is plain PPO
    return cfg.algo


def algo_class_for(cfg: RunConfig) -> type[BaseAlgorithm]:
    """The algorithm class for the config, from the algorithm table."""
    return algos.ALGORITHMS[algo_name(cfg)]


def check_algo_fits(cfg: RunConfig, action_space: gym.Space) -> None:
    """Raise :class:`ConfigError` where the config's algorithm cannot act in ``action_space``."""
    if cfg.algo == "sac" and not isinstance(action_space, gym.spaces.Box):
        raise ConfigError(
            f"SAC needs continuous (Box) actions but '{cfg.env}' has {action_space}; use --algo ppo or a2c"
        )


def build_model(cfg: RunConfig, env: Any, tensorboard_log: str | None = None) -> BaseAlgorithm:
    """An SB3 model for the config (PPO/A2C with the KGRL policy, or SAC with HER on dict envs, or one
    of the baselines' algorithms and policies)."""
    if cfg.method != "rl":
        resolve(cfg.knowledge)  # unknown names fail here, before any env work
    resolve_regulations(cfg.regulations)
    check_algo_fits(cfg, env.action_space)
    algo_kwargs = algo_kwargs_for(cfg, env)
    return algo_class_for(cfg)(
        policy_class_for(cfg, env.observation_space),
        env,
        policy_kwargs=policy_kwargs_for(cfg, env.observation_space),
        seed=cfg.seed,
        device=cfg.device,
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
    return True if cfg.deterministic_eval is None else cfg.deterministic_eval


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
