"""Train and evaluate one run; a run directory holds everything it produced.

``RUN_DIR/``: ``config.yaml`` (resolved), ``progress.csv`` (SB3 CSV log), ``tb/`` (TensorBoard),
``model.zip``, ``eval.json``, ``learning_curve.png`` and, with ``checkpoint_freq``, ``checkpoints/``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch as th
import yaml
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.policies import ActorCriticPolicy, MultiInputActorCriticPolicy
from stable_baselines3.common.torch_layers import CombinedExtractor

from kgrl.envs import EnvSpec, is_minigrid, make_env
from kgrl.errors import ConfigError, ObservationSpaceError, RunDirError
from kgrl.evaluation import EvalResult, evaluate
from kgrl.experiments.config import RunConfig
from kgrl.explain import AttentionTrace
from kgrl.knowledge.base import resolve
from kgrl.loading import ALGO_CLASSES, load
from kgrl.nn.extractors import MiniGridCNN
from kgrl.policies.actor_critic import KGRLActorCriticPolicy

ACTIVATIONS = {"tanh": th.nn.Tanh, "relu": th.nn.ReLU, "elu": th.nn.ELU, "leaky_relu": th.nn.LeakyReLU}
EVAL_SEED_OFFSET = 10_000  # evaluation envs never share seeds with training envs


def set_threads(threads: int) -> None:
    """Torch intra-op threads. With envs stepping in the same process and nets this small, extra
    threads mostly spin: one thread measured several times faster per forward pass on 2 busy cores."""
    if threads > 0:
        th.set_num_threads(threads)


def env_spec(cfg: RunConfig, env_id: str | None = None) -> EnvSpec:
    return EnvSpec(env_id or cfg.env, view_size=cfg.view_size, goal_scale=cfg.goal_scale)


def policy_kwargs_for(cfg: RunConfig, observation_space: gym.Space) -> dict[str, Any]:
    """SB3 policy kwargs from the config: activation names to classes, the right extractor."""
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
    if cfg.method == "kgrl":
        pk["knowledge"] = list(cfg.knowledge)
    else:
        for key in KGRLActorCriticPolicy.kgrl_options:  # every KGRL option (SAC's are a subset)
            pk.pop(key, None)
    return pk


def policy_class_for(cfg: RunConfig, observation_space: gym.Space) -> Any:
    if cfg.algo == "sac":
        from kgrl.policies.sac import KGRLSACPolicy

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


def build_model(cfg: RunConfig, env: Any, tensorboard_log: str | None = None) -> BaseAlgorithm:
    """An SB3 model for the config (PPO/A2C with the KGRL policy, or SAC with HER on dict envs)."""
    if cfg.method == "kgrl":
        resolve(cfg.knowledge)  # unknown names fail here, before any env work
    if cfg.algo == "sac" and not isinstance(env.action_space, gym.spaces.Box):
        raise ConfigError(
            f"SAC needs continuous (Box) actions but '{cfg.env}' has {env.action_space}; use --algo ppo or a2c"
        )
    algo_kwargs = dict(cfg.algo_kwargs)
    if cfg.algo == "sac":
        from kgrl.experiments.sac_setup import sac_algo_kwargs

        algo_kwargs = sac_algo_kwargs(algo_kwargs, env)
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


def uses_inner_sac(cfg: RunConfig) -> bool:
    """Whether the run trains SAC-KGRL's inner policy apart too (``inner_sac``; plain SAC has no inner policy)."""
    return cfg.algo == "sac" and cfg.method == "kgrl" and cfg.inner_sac


def algo_class_for(cfg: RunConfig) -> type[BaseAlgorithm]:
    """SB3's algorithm class for the config; :class:`~kgrl.algos.InnerPolicySAC` with ``inner_sac``."""
    if uses_inner_sac(cfg):
        from kgrl.algos import InnerPolicySAC

        return InnerPolicySAC
    return ALGO_CLASSES[cfg.algo]


def default_run_dir(cfg: RunConfig) -> Path:
    return Path("runs") / f"{cfg.env}_{cfg.algo}-{cfg.method}_s{cfg.seed}"


def train(
    cfg: RunConfig,
    run_dir: str | Path | None = None,
    progress_bar: bool = True,
    overwrite: bool = False,
    callbacks: Sequence[BaseCallback] = (),
) -> tuple[Path, EvalResult]:
    """Train, save, evaluate and plot one run. Returns the run directory and the evaluation.

    :param overwrite: replace the results of an earlier run in ``run_dir`` (otherwise an error).
    :param callbacks: more SB3 callbacks for ``learn`` (after the runner's own checkpoints).
    """
    run_dir = Path(run_dir) if run_dir else default_run_dir(cfg)
    if (run_dir / "model.zip").exists() and not overwrite:
        raise RunDirError(
            f"run directory '{run_dir}' already holds a trained model; choose another --out, or pass --overwrite"
        )
    run_dir.mkdir(parents=True, exist_ok=True)
    set_threads(cfg.threads)
    (run_dir / "config.yaml").write_text(yaml.safe_dump(cfg.to_dict(), sort_keys=False))
    env = make_env(env_spec(cfg), n_envs=cfg.n_envs, seed=cfg.seed, vec_env=cfg.vec_env)
    model = build_model(cfg, env)
    model.set_logger(configure(str(run_dir), ["csv", "tensorboard"]))
    all_callbacks: list[BaseCallback] = []
    if cfg.checkpoint_freq > 0:
        all_callbacks.append(
            CheckpointCallback(
                save_freq=max(cfg.checkpoint_freq // cfg.n_envs, 1),
                save_path=str(run_dir / "checkpoints"),
                name_prefix="model",
                save_replay_buffer=cfg.algo == "sac",
            )
        )
    start = time.perf_counter()
    all_callbacks.extend(callbacks)
    model.learn(cfg.timesteps, callback=CallbackList(all_callbacks), progress_bar=progress_bar)
    train_seconds = time.perf_counter() - start
    model.save(run_dir / "model.zip")
    model.logger.close()
    env.close()
    (run_dir / "train.json").write_text(
        json.dumps(
            {
                "timesteps": int(model.num_timesteps),
                "seconds": train_seconds,
                "fps": model.num_timesteps / train_seconds,
            },
            indent=2,
        )
    )
    from kgrl.plots import plot_learning_curve

    plot_learning_curve(
        run_dir / "progress.csv", run_dir / "learning_curve.png", title=f"{cfg.env} {cfg.algo}-{cfg.method}"
    )
    result = evaluate_run(run_dir, model=model, save="eval")
    return run_dir, result


def read_run_config(run_dir: str | Path) -> RunConfig:
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunDirError(f"run directory '{run_dir}' does not exist; pass a directory written by `kgrl train`")
    path = run_dir / "config.yaml"
    if not path.is_file():
        raise RunDirError(f"'{run_dir}' has no config.yaml: it is not a kgrl run directory (or it is incomplete)")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise RunDirError(f"'{path}' is corrupt ({e}); retrain or restore it") from e
    if not isinstance(data, dict):
        raise RunDirError(f"'{path}' is corrupt: expected a mapping; retrain or restore it")
    try:
        return RunConfig.from_dict(data, where=str(path))
    except ConfigError as e:
        raise RunDirError(str(e)) from e


def evaluate_run(
    run_dir: str | Path,
    *,
    env_id: str | None = None,
    episodes: int | None = None,
    knowledge: list[str] | None = None,
    deterministic: bool | None = None,
    seed: int | None = None,
    goal_scale: float | None = None,
    model: BaseAlgorithm | None = None,
    save: bool | str = True,
) -> EvalResult:
    """Evaluate a run's model (optionally on another env, with another knowledge set).

    :param save: write the result into the run directory: ``True`` names the file after every setting
        that changes the result (env, knowledge, goal scale, greedy or sampled, episodes, seed), and never
        replaces an earlier result that differs (a ``-2``, ``-3``, ... suffix is added); a string is the
        file's own stem (``"eval"`` for the evaluation that ``train`` runs); ``False`` writes nothing.
    """
    run_dir = Path(run_dir)
    cfg = read_run_config(run_dir)
    if goal_scale is not None:
        cfg.goal_scale = goal_scale
    set_threads(cfg.threads)
    if model is None or knowledge is not None:
        model = load(run_dir / "model.zip", cfg.algo, knowledge=knowledge, device=cfg.device)
    n_episodes = episodes or cfg.eval_episodes
    n_envs = min(n_episodes, 10)
    eval_seed = (cfg.seed if seed is None else seed) + EVAL_SEED_OFFSET
    env = make_env(env_spec(cfg, env_id), n_envs=n_envs, seed=eval_seed)
    try:
        check_observation_space(model.observation_space, env.observation_space, cfg.env, env_id or cfg.env)
    except ObservationSpaceError:
        env.close()
        raise
    if deterministic is None:
        deterministic = cfg.deterministic_eval
    if deterministic is None:  # sampled for discrete (as rl-starter-files evaluates), greedy for continuous
        deterministic = not isinstance(env.action_space, gym.spaces.Discrete)
    # Seed the policy's sampling too, so that `kgrl eval` reproduces the evaluation printed after training.
    model.set_random_seed(eval_seed)
    result = evaluate(model, env, n_episodes, deterministic=deterministic)
    env.close()
    result.env = env_id or cfg.env
    result.knowledge = model.policy.knowledge_names if hasattr(model.policy, "knowledge_names") else []
    result.seed = eval_seed - EVAL_SEED_OFFSET
    result.goal_scale = cfg.goal_scale
    if isinstance(save, str):  # the run's own evaluation: `train` owns it
        result.path = run_dir / f"{save}.json"
        result.path.write_text(json.dumps(result.to_dict(), indent=2))
    elif save:
        result.path = _write_new(run_dir, _eval_stem(result), result.to_dict())
    return result


def explain_run(
    run_dir: str | Path,
    *,
    env_id: str | None = None,
    knowledge: list[str] | None = None,
    seed: int = 0,
    deterministic: bool = False,
) -> tuple[AttentionTrace, Path, Path]:
    """Play one episode with a run's model and record the attention at every step (paper Figure 4).

    Writes ``RUN_DIR/attention.json`` and ``RUN_DIR/attention.png``.

    :param env_id: play on another env (its observations must have the trained layout).
    :param knowledge: explain with another knowledge set.
    :param seed: episode seed (offset as evaluation seeds are, away from the training envs').
    :return: the trace and the paths of the JSON and the plot.
    """
    from kgrl.explain import attention_trace, plot_trace, save_trace

    run_dir = Path(run_dir)
    cfg = read_run_config(run_dir)
    set_threads(cfg.threads)
    model = load(run_dir / "model.zip", cfg.algo, knowledge=knowledge, device=cfg.device)
    env = make_env(env_spec(cfg, env_id), n_envs=1, seed=seed + EVAL_SEED_OFFSET)
    try:
        check_observation_space(model.observation_space, env.observation_space, cfg.env, env_id or cfg.env)
        trace = attention_trace(model, env, deterministic=deterministic)
    finally:
        env.close()
    json_path = save_trace(trace, run_dir / "attention.json")
    png = plot_trace(trace, run_dir / "attention.png", title=f"{env_id or cfg.env}: attention over one episode")
    return trace, json_path, png


def _shapes(space: gym.Space) -> dict[str, tuple[int, ...]] | tuple[int, ...] | None:
    if isinstance(space, gym.spaces.Dict):
        return {k: tuple(v.shape or ()) for k, v in space.spaces.items()}
    return None if space.shape is None else tuple(space.shape)


def check_observation_space(trained: gym.Space, env_space: gym.Space, trained_env: str, env_id: str) -> None:
    """Raise :class:`ObservationSpaceError` if a model trained on ``trained`` cannot read ``env_space``."""
    if _shapes(trained) != _shapes(env_space) or type(trained) is not type(env_space):
        hint = (
            " (FetchReachModified-v4 is Reach with PickAndPlace's 25-dim layout, for transfer between the two)"
            if "Fetch" in trained_env and "Fetch" in env_id
            else ""
        )
        raise ObservationSpaceError(
            f"the model was trained on {trained_env}, whose observations are {_shapes(trained)}, but {env_id} gives "
            f"{_shapes(env_space)}; evaluate it on an env with the same observation layout{hint}"
        )


def _eval_stem(result: EvalResult) -> str:
    """A file stem naming every setting of an evaluation."""
    kg = ",".join(result.knowledge) if result.knowledge else "none"
    mode = "greedy" if result.deterministic else "sampled"
    stem = f"eval_{result.env}_kg-{kg}_{mode}_{len(result.returns)}ep_seed{result.seed}_goal{result.goal_scale:g}"
    return stem.replace(":", "-").replace("/", "-")


def _write_new(run_dir: Path, stem: str, data: dict[str, Any]) -> Path:
    """Write ``data`` as ``run_dir/stem.json``, unless a different result is there: then ``stem-2.json``, ...
    (the same result again is left as it is)."""
    text = json.dumps(data, indent=2)
    for n in range(1, 10_000):
        path = run_dir / (f"{stem}.json" if n == 1 else f"{stem}-{n}.json")
        if not path.exists():
            path.write_text(text)
            return path
        if path.read_text() == text:
            return path
    raise RunDirError(f"'{run_dir}' holds 10,000 evaluations named {stem}; move some elsewhere")
