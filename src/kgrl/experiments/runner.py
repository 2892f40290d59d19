"""Train and evaluate one run; a run directory holds everything it produced.

``RUN_DIR/``: ``config.yaml`` (resolved), ``progress.csv`` (SB3 CSV log), ``tb/`` (TensorBoard),
``model.zip``, ``eval.json``, ``learning_curve.png``, ``checkpoints/`` and, with ``eval_every``,
``evaluations.jsonl`` (the evaluation curve).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import signal
import sys
import threading
import time
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch as th
import yaml
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
from stable_baselines3.common.policies import ActorCriticPolicy, MultiInputActorCriticPolicy
from stable_baselines3.common.torch_layers import CombinedExtractor

from kgrl import __version__
from kgrl.callbacks import EVALUATIONS, AttentionLogger, EvalCurve
from kgrl.envs import EnvSpec, is_fetch, is_minigrid, make_env
from kgrl.errors import (
    CheckpointError,
    ConfigError,
    KgrlError,
    ObservationSpaceError,
    RunDirError,
    TrainingInterrupted,
    TrainingStopped,
)
from kgrl.evaluation import EvalResult, evaluate
from kgrl.experiments.checkpoints import (
    CHECKPOINTS,
    Checkpoint,
    RunCheckpoints,
    latest_checkpoint,
    list_checkpoints,
    load_log_state,
    load_pickle,
    load_rng_state,
    restore_buffer,
    set_aside,
    set_rng_state,
    write_checkpoint,
)
from kgrl.experiments.config import DISCRETE_ONLY_METHODS, RunConfig
from kgrl.experiments.run_log import PROGRESS, csv_rows, run_logger
from kgrl.explain import AttentionTrace
from kgrl.knowledge.base import Knowledge, evaluate_knowledge, resolve
from kgrl.loading import ALGO_CLASSES, load, policy_knowledge
from kgrl.nn.extractors import MiniGridCNN
from kgrl.policies.actor_critic import KGRLActorCriticPolicy
from kgrl.policies.core import action_size

ACTIVATIONS = {"tanh": th.nn.Tanh, "relu": th.nn.ReLU, "elu": th.nn.ELU, "leaky_relu": th.nn.LeakyReLU}
EVAL_SEED_OFFSET = 10_000  # evaluation envs never share seeds with training envs
CURVE_SEED_OFFSET = 30_000  # the evaluations during training (--eval-every): seeds of their own too
DEMO_SEED = 20_000  # SAC-BC's demonstrations: one env seed for every run, apart from training and evaluation
RUN_INFO = "kgrl.json"  # the kgrl version and run-directory format that wrote a run
LOG_INTERVALS = {"ppo": 1, "a2c": 100}  # SB3's learn() defaults: rollouts between two log rows
RUN_FORMAT = 1  # bumped when a run directory written before can no longer be read


def set_threads(threads: int) -> None:
    """Torch intra-op threads. With envs stepping in the same process and nets this small, extra
    threads mostly spin: one thread measured several times faster per forward pass on 2 busy cores."""
    if threads > 0:
        th.set_num_threads(threads)


def env_spec(cfg: RunConfig, env_id: str | None = None) -> EnvSpec:
    return EnvSpec(env_id or cfg.env, view_size=cfg.view_size, goal_scale=cfg.goal_scale)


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
    if cfg.method == "kgrl" and cfg.algo == "sac":
        pk.setdefault("attention_entropy", cfg.attention_entropy)
    return pk


def policy_class_for(cfg: RunConfig, observation_space: gym.Space) -> Any:
    if cfg.method == "bc":
        from kgrl.policies.knowledge_only import KnowledgePolicy

        return KnowledgePolicy
    if cfg.method in DISCRETE_ONLY_METHODS:
        from kgrl.policies.fusion import A2TPolicy, KoGuNPolicy

        return {"a2t": A2TPolicy, "kogun": KoGuNPolicy}[cfg.method]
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
        return {}  # KnowledgeOnly: nothing to set
    if cfg.algo == "sac":
        from kgrl.experiments.sac_setup import sac_algo_kwargs

        kwargs = sac_algo_kwargs(cfg.algo_kwargs, env)
    else:
        kwargs = dict(cfg.algo_kwargs)
    if cfg.method == "rl+bc":
        kwargs.update(bc_knowledge=list(cfg.knowledge), bc_coef=cfg.bc_coef, **demo_kwargs(cfg))
    if uses_inner_sac(cfg) and cfg.handover > 0:
        kwargs["handover_episodes"] = cfg.handover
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


def build_model(cfg: RunConfig, env: Any, tensorboard_log: str | None = None) -> BaseAlgorithm:
    """An SB3 model for the config (PPO/A2C with the KGRL policy, or SAC with HER on dict envs, or one
    of the baselines' algorithms and policies)."""
    if cfg.method != "rl":
        resolve(cfg.knowledge)  # unknown names fail here, before any env work
    if cfg.algo == "sac" and not isinstance(env.action_space, gym.spaces.Box):
        raise ConfigError(
            f"SAC needs continuous (Box) actions but '{cfg.env}' has {env.action_space}; use --algo ppo or a2c"
        )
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
    bc = getattr(model, "_bc", None)
    return policy_knowledge(model.policy) or ([bc] if bc is not None else [])


def check_knowledge_fits(model: BaseAlgorithm, cfg: RunConfig) -> None:
    """Call the model's knowledge once on a real observation of the env (a probe env of its own, so the
    training env's episodes are untouched); raise :class:`ObservationSpaceError` if it cannot read it."""
    knowledge = model_knowledge(model)
    if not knowledge:
        return
    n_actions, action_dim = action_size(model.action_space)
    size = n_actions if n_actions is not None else action_dim
    probe = make_env(env_spec(cfg), n_envs=1, seed=cfg.seed + EVAL_SEED_OFFSET)
    try:
        obs, _ = model.policy.obs_to_tensor(probe.reset())
        with th.no_grad():
            evaluate_knowledge(knowledge, obs, size)
    except KgrlError as e:
        shape = _shapes(probe.observation_space)
        raise ObservationSpaceError(
            f"the knowledge cannot act on {cfg.env}, whose observations are {shape}: {e}"
        ) from e
    finally:
        probe.close()


def uses_inner_sac(cfg: RunConfig) -> bool:
    """Whether the run trains SAC-KGRL's inner policy apart too (``inner_sac``; plain SAC has no inner policy)."""
    return cfg.algo == "sac" and cfg.method == "kgrl" and cfg.inner_sac


def algo_class_for(cfg: RunConfig) -> type[BaseAlgorithm]:
    """The algorithm class for the config: SB3's, or kgrl's subclass of it for the method
    (:class:`~kgrl.algos.KGRLPPO` for PPO-KGRL, :class:`~kgrl.algos.InnerPolicySAC` with ``inner_sac``,
    PPO-BC / A2C-BC / SAC-BC for ``rl+bc``,
    :class:`~kgrl.algos.KnowledgeOnly` for ``bc``)."""
    from kgrl import algos

    if cfg.method == "bc":
        return algos.KnowledgeOnly
    if cfg.method == "rl+bc":
        return {"ppo": algos.PPOBC, "a2c": algos.A2CBC, "sac": algos.SACBC}[cfg.algo]
    if uses_inner_sac(cfg):
        return algos.InnerPolicySAC
    if cfg.method == "kgrl" and cfg.algo == "ppo":
        return algos.KGRLPPO  # each knowledge computed once per collected state, not once per epoch
    return ALGO_CLASSES[cfg.algo]


def default_run_dir(cfg: RunConfig) -> Path:
    return Path("runs") / f"{cfg.env}_{cfg.algo}-{cfg.method}_s{cfg.seed}"


def train(
    cfg: RunConfig,
    run_dir: str | Path | None = None,
    progress_bar: bool = True,
    overwrite: bool = False,
    callbacks: Sequence[BaseCallback] = (),
    init: str | Path | None = None,
) -> tuple[Path, EvalResult]:
    """Train, save, evaluate and plot one run. Returns the run directory and the evaluation.

    Checkpoints are written as training goes (``cfg.checkpoint_minutes``, ``cfg.checkpoint_freq``);
    :func:`resume` continues a run that was killed. Ctrl-C writes a checkpoint and stops
    (:class:`~kgrl.errors.TrainingInterrupted`); a knowledge function that fails stops the run with
    :class:`~kgrl.errors.TrainingStopped`, its checkpoints intact.

    :param overwrite: replace the results of an earlier run in ``run_dir`` (otherwise an error).
    :param callbacks: more SB3 callbacks for ``learn`` (after the runner's own checkpoints).
    :param init: start from the agent of this run directory instead of a fresh one, with ``cfg``'s
        knowledge set: keys are matched by name (new names get fresh keys, removed ones are dropped),
        every other parameter and the optimizer's state carry over. The frame count starts at 0.
    """
    run_dir = Path(run_dir) if run_dir else default_run_dir(cfg)
    if init is not None and Path(init).resolve() == run_dir.resolve():
        raise RunDirError(f"--init reads '{init}'; write the new run elsewhere (--out)")
    last = latest_checkpoint(run_dir)
    if not overwrite and is_finished(run_dir):
        raise RunDirError(
            f"run directory '{run_dir}' already holds a trained model; choose another --out, or pass --overwrite"
        )
    if not overwrite and last is not None:
        raise RunDirError(
            f"run directory '{run_dir}' holds an unfinished run (checkpoint at frame {last.frames}); continue it with "
            f"`kgrl train --resume {run_dir}`, or pass --overwrite to start again"
        )
    set_threads(cfg.threads)
    env = make_env(env_spec(cfg), n_envs=cfg.n_envs, seed=cfg.seed, vec_env=cfg.vec_env)
    try:
        model = build_model(cfg, env) if init is None else _init_model(cfg, Path(init), env)
        check_knowledge_fits(model, cfg)  # before anything is written
    except Exception:
        env.close()
        raise
    if overwrite:
        _clear_run(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.yaml").write_text(yaml.safe_dump(cfg.to_dict(), sort_keys=False))
    (run_dir / RUN_INFO).write_text(json.dumps({"kgrl_version": __version__, "run_format": RUN_FORMAT}, indent=2))
    model.set_logger(run_logger(run_dir))
    return _learn_and_finish(cfg, run_dir, model, env, progress_bar, callbacks, resumed_from=None)


def _init_model(cfg: RunConfig, init: Path, env: Any) -> BaseAlgorithm:
    """The agent of run ``init``, with ``cfg``'s knowledge set and seed, to train on ``env``."""
    init_cfg = read_run_config(init)
    if init_cfg.algo != cfg.algo or init_cfg.method != cfg.method:
        raise ConfigError(
            f"--init {init} is a {init_cfg.algo}-{init_cfg.method} run; this run is {cfg.algo}-{cfg.method}: "
            "give the same --algo and --method"
        )
    mine = {k: v for k, v in cfg.policy_kwargs.items() if k != "knowledge"}
    theirs = {k: v for k, v in init_cfg.policy_kwargs.items() if k != "knowledge"}
    if mine != theirs:
        changed = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
        raise ConfigError(
            f"--init {init}: the network is the init run's, so policy_kwargs cannot change ({', '.join(changed)}); "
            "leave them as they were, or train a new agent"
        )
    knowledge = cfg.knowledge if cfg.method == "kgrl" else None
    algo_kwargs = algo_kwargs_for(cfg, env)
    try:
        # The new run's training settings (learning rate, rollout length, ...) replace the saved ones.
        model = load(init / "model.zip", init_cfg.algo, knowledge=knowledge, env=env, device=cfg.device, **algo_kwargs)
    except ValueError as e:  # SB3's check of the spaces on load
        if isinstance(e, KgrlError):
            raise
        raise ObservationSpaceError(
            f"the agent of '{init}' was trained on {init_cfg.env} and cannot act on {cfg.env} ({e}); "
            "give an env with the same observations and actions"
        ) from e
    model.set_random_seed(cfg.seed)
    return model


def resume(
    run_dir: str | Path, progress_bar: bool = True, callbacks: Sequence[BaseCallback] = ()
) -> tuple[Path, EvalResult]:
    """Continue a run that was killed or interrupted from its last good checkpoint, to its frame count.

    ``progress.csv`` and the TensorBoard events go on where the checkpoint left them (no duplicated and
    no missing rows). A checkpoint that cannot be read is skipped for the one before it, with a warning.
    Where the env's state was saved (MiniGrid), the resumed run repeats what the uninterrupted run would
    have done; where it could not be (Fetch's MuJoCo envs rebuild themselves on unpickling), the envs
    start fresh episodes and HER's last, unfinished episode is cut.
    """
    run_dir = Path(run_dir)
    cfg = read_run_config(run_dir)
    if is_finished(run_dir):
        raise RunDirError(f"run '{run_dir}' has finished (model.zip and train.json are there): nothing to resume")
    found = list_checkpoints(run_dir)
    if not found:
        raise RunDirError(
            f"run '{run_dir}' has no complete checkpoint to resume from; start it again with `kgrl train --overwrite`"
        )
    set_threads(cfg.threads)
    errors = []
    for ckpt in reversed(found):
        try:
            model, env = _restore(cfg, run_dir, ckpt)
        except (CheckpointError, RunDirError) as e:
            errors.append(f"frame {ckpt.frames}: {e}")
            aside = set_aside(ckpt)  # kept, but out of the way of the checkpoints the resumed run writes
            warnings.warn(
                f"checkpoint at frame {ckpt.frames} cannot be read ({e}); moved to {aside.name}, trying an older one",
                stacklevel=2,
            )
            continue
        return _learn_and_finish(cfg, run_dir, model, env, progress_bar, callbacks, resumed_from=ckpt)
    raise RunDirError(f"no checkpoint of '{run_dir}' can be read: {'; '.join(errors)}")


def _restore(cfg: RunConfig, run_dir: Path, ckpt: Checkpoint) -> tuple[BaseAlgorithm, Any]:
    """The model and env of a checkpoint, with the log continued and the random states restored."""
    manifest = ckpt.manifest
    env_state = bool(manifest.get("env_state"))
    env = load_pickle(ckpt.path / "env.pkl", "env state") if env_state else None
    if env is None:
        env = make_env(env_spec(cfg), n_envs=cfg.n_envs, seed=cfg.seed, vec_env=cfg.vec_env)
    # force_reset=False keeps the observation the run stopped at (SB3 would reset the env on load).
    model = load(
        ckpt.path / "model.zip", cfg.algo, env=env, device=cfg.device, force_reset=not env_state, **demo_kwargs(cfg)
    )
    if (ckpt.path / "replay_buffer.pkl").is_file():
        restore_buffer(model, ckpt.path / "replay_buffer.pkl", truncate_last_trajectory=not env_state)  # type: ignore[arg-type]
    logger = run_logger(run_dir, resume_rows=int(manifest.get("log_rows", 0)), resume_step=ckpt.frames)
    pending = load_log_state(ckpt.path / "logger.json")
    logger.name_to_value.update(pending["name_to_value"])
    logger.name_to_count.update(pending["name_to_count"])
    logger.name_to_excluded.update(pending["name_to_excluded"])
    model.set_logger(logger)
    set_rng_state(load_rng_state(ckpt.path / "rng.pt"), model)  # last: nothing above may draw from it
    return model, env


def eval_deterministic(cfg: RunConfig) -> bool:
    """Greedy evaluation unless the config says otherwise: SB3's evaluate_policy default, except sampled on
    MiniGrid (its presets say so too)."""
    return cfg.deterministic_eval if cfg.deterministic_eval is not None else not is_minigrid(cfg.env)


def eval_curve(cfg: RunConfig, run_dir: Path, resumed_at: int | None) -> EvalCurve:
    """The evaluation during training that ``cfg.eval_every`` asks for (``RUN_DIR/evaluations.jsonl``)."""
    episodes = cfg.eval_curve_episodes
    return EvalCurve(
        lambda: make_env(env_spec(cfg), n_envs=min(episodes, 10), seed=cfg.seed + CURVE_SEED_OFFSET),
        run_dir / EVALUATIONS,
        every=cfg.eval_every,
        episodes=episodes,
        deterministic=eval_deterministic(cfg),
        resumed_at=resumed_at,
    )


def is_finished(run_dir: Path) -> bool:
    """A run is finished once its ``train.json`` is written (the last step of training)."""
    return (run_dir / "model.zip").is_file() and (run_dir / "train.json").is_file()


def _clear_run(run_dir: Path) -> None:
    """What ``--overwrite`` replaces: the earlier run's model, checkpoints and logs (evaluations stay)."""
    import shutil

    shutil.rmtree(run_dir / CHECKPOINTS, ignore_errors=True)
    for name in ("model.zip", "train.json", PROGRESS, "learning_curve.png", EVALUATIONS):
        (run_dir / name).unlink(missing_ok=True)
    for events in run_dir.glob("events.out.tfevents*"):
        events.unlink()


def _learn_and_finish(
    cfg: RunConfig,
    run_dir: Path,
    model: BaseAlgorithm,
    env: Any,
    progress_bar: bool,
    callbacks: Sequence[BaseCallback],
    resumed_from: Checkpoint | None,
) -> tuple[Path, EvalResult]:
    seconds_before = float(resumed_from.manifest.get("train_seconds", 0.0)) if resumed_from else 0.0
    start = time.perf_counter()

    def write(m: BaseAlgorithm) -> Checkpoint:
        return write_checkpoint(
            m,
            env,
            run_dir,
            log_rows=csv_rows(m.logger),
            keep=cfg.keep_checkpoints,
            version=__version__,
            extra={"train_seconds": seconds_before + time.perf_counter() - start},
        )

    checkpoints = RunCheckpoints(write, every_frames=cfg.checkpoint_freq, every_minutes=cfg.checkpoint_minutes)
    attention = AttentionLogger()  # rollout/weight/<name>; nothing to log for method rl
    learn_callbacks: list[BaseCallback] = [checkpoints, attention]
    learn_kwargs: dict[str, Any] = {}
    if isinstance(model, OnPolicyAlgorithm):
        # SB3 counts log intervals from each learn() call; a resumed run would log at other frames.
        # Count them from the run's start instead (and log time/iterations for the whole run).
        learn_callbacks.append(RunLogSchedule(LOG_INTERVALS.get(cfg.algo, 1)))
        learn_kwargs["log_interval"] = None
    if cfg.eval_every:
        learn_callbacks.append(eval_curve(cfg, run_dir, resumed_from.frames if resumed_from else None))
    try:
        with _stop_on_sigint(checkpoints):
            model.learn(
                cfg.timesteps - (model.num_timesteps if resumed_from else 0),
                callback=CallbackList([*learn_callbacks, *callbacks]),
                progress_bar=progress_bar,
                reset_num_timesteps=resumed_from is None,
                **learn_kwargs,
            )
    except CheckpointError:
        raise
    except KgrlError as e:  # a knowledge function failed in the middle of training
        last = checkpoints.last or latest_checkpoint(run_dir)
        where = f"from the checkpoint at frame {last.frames}" if last else "(no checkpoint was written)"
        raise TrainingStopped(
            f"training stopped at frame {model.num_timesteps}: {e}. Once that is fixed, resume {where} with "
            f"`kgrl train --resume {run_dir}`"
        ) from e
    finally:
        model.logger.close()
        if checkpoints.stopped or sys.exc_info()[0] is not None:
            _close_quietly(env)  # a broken env must not hide the error that stopped the run
    if checkpoints.stopped:
        frames = checkpoints.last.frames if checkpoints.last else model.num_timesteps
        raise TrainingInterrupted(
            f"interrupted: checkpoint written at frame {frames} of {cfg.timesteps}; continue with "
            f"`kgrl train --resume {run_dir}`"
        )
    train_seconds = seconds_before + time.perf_counter() - start
    _close_quietly(env)
    # model.zip is written whole (to a temporary file, renamed); train.json, written last, marks the run
    # finished: a run stopped before it resumes from its checkpoints.
    save_whole(model, run_dir / "model.zip")
    from kgrl.plots import plot_learning_curve

    plot_learning_curve(run_dir / PROGRESS, run_dir / "learning_curve.png", title=f"{cfg.env} {cfg.algo}-{cfg.method}")
    result = evaluate_run(run_dir, model=model, save="eval")
    info = {
        "timesteps": int(model.num_timesteps),
        "seconds": train_seconds,
        "fps": model.num_timesteps / train_seconds,
        "resumed_from": resumed_from.frames if resumed_from else None,
        "attention": attention.last,  # mean weights over the last rollout (or replay states)
    }
    tmp_info = run_dir / "train.json.tmp"
    tmp_info.write_text(json.dumps(info, indent=2))
    os.replace(tmp_info, run_dir / "train.json")
    return run_dir, result


def save_whole(model: BaseAlgorithm, path: Path) -> None:
    """``model.save(path)`` written to a temporary file and renamed: a kill leaves the old file or the new
    one, never half of one."""
    tmp = path.with_name(path.name + ".tmp.zip")  # SB3 adds .zip to a name without it
    model.save(tmp)
    os.replace(tmp, path)


def _close_quietly(env: Any) -> None:
    try:
        env.close()
    except (OSError, EOFError) as e:  # e.g. a SubprocVecEnv whose workers are gone
        warnings.warn(f"closing the env failed ({type(e).__name__}: {e})", stacklevel=2)


class RunLogSchedule(BaseCallback):
    """Write a log row every ``interval`` rollouts counted from the run's start (what SB3's
    ``log_interval`` does, counted from each ``learn`` call), with ``time/iterations`` for the whole run."""

    def __init__(self, interval: int):
        super().__init__()
        self.interval = interval

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        model = self.model
        iteration = model.num_timesteps // (model.n_steps * model.n_envs)  # type: ignore[attr-defined]
        if iteration % self.interval == 0:
            model.dump_logs(iteration)  # type: ignore[attr-defined]


@contextlib.contextmanager
def _stop_on_sigint(checkpoints: RunCheckpoints) -> Iterator[None]:
    """The first Ctrl-C asks for a checkpoint and a stop at the next rollout start; a second one stops now."""
    if threading.current_thread() is not threading.main_thread():
        yield  # signal handlers can only be set in the main thread
        return

    def handler(signum: int, frame: Any) -> None:
        print(
            "\nCtrl-C: writing a checkpoint at the next rollout start, then stopping (Ctrl-C again: now)",
            file=sys.stderr,
        )
        checkpoints.request_stop()
        signal.signal(signal.SIGINT, previous)

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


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
    check_run_format(run_dir)
    try:
        return RunConfig.from_dict(data, where=str(path))
    except ConfigError as e:
        raise RunDirError(str(e)) from e


def check_run_format(run_dir: Path) -> None:
    """Raise :class:`RunDirError` if another kgrl wrote ``run_dir`` in a format this one cannot read.

    A run directory without ``kgrl.json`` predates it and has this format (1).
    """
    path = run_dir / RUN_INFO
    if not path.is_file():
        return
    try:
        info = json.loads(path.read_text())
        fmt, version = info["run_format"], info.get("kgrl_version", "?")
    except (ValueError, KeyError, TypeError) as e:
        raise RunDirError(f"'{path}' is corrupt ({type(e).__name__}: {e}); restore it, or delete it") from e
    if fmt != RUN_FORMAT:
        raise RunDirError(
            f"'{run_dir}' was written by kgrl {version} (run format {fmt}), which this kgrl {__version__} (run format "
            f"{RUN_FORMAT}) cannot read; use kgrl {version} for it (pip install kgrl=={version}), or train it again"
        )


def evaluate_run(
    run_dir: str | Path,
    *,
    env_id: str | None = None,
    episodes: int | None = None,
    knowledge: list[str] | None = None,
    deterministic: bool | None = None,
    seed: int | None = None,
    goal_scale: float | None = None,
    inner: bool = True,
    model: BaseAlgorithm | None = None,
    model_file: str | Path | None = None,
    save: bool | str = True,
) -> EvalResult:
    """Evaluate a run's model (optionally on another env, with another knowledge set).

    :param inner: act with the inner policy; ``False`` leaves it out and renormalises the weights over the
        knowledge (paper Table 2, "KG1+KG2").
    :param model_file: evaluate this saved model (a snapshot written during training) instead of the
        run's ``model.zip``.
    :param save: write the result into the run directory: ``True`` names the file after every setting
        that changes the result (env, knowledge, inner policy, goal scale, greedy or sampled, episodes,
        seed), and never replaces an earlier result that differs (a ``-2``, ``-3``, ... suffix is added);
        a string is the file's own stem (``"eval"`` for the evaluation that ``train`` runs); ``False``
        writes nothing.
    """
    run_dir = Path(run_dir)
    cfg = read_run_config(run_dir)
    if goal_scale is not None:
        cfg.goal_scale = goal_scale
    set_threads(cfg.threads)
    if model is None or knowledge is not None or not inner or model_file is not None:
        path = Path(model_file) if model_file is not None else run_dir / "model.zip"
        model = load(path, cfg.algo, knowledge=knowledge, device=cfg.device)
    if not inner:
        if not hasattr(model.policy, "set_inner"):
            raise ConfigError(f"this model has no inner policy to leave out (method {cfg.method}; only kgrl's has one)")
        try:
            model.policy.set_inner(False)
        except ValueError as e:
            raise ConfigError(f"{e}; give --knowledge with --no-inner") from e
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
        deterministic = eval_deterministic(cfg)
    # Seed the policy's sampling too, so that `kgrl eval` reproduces the evaluation printed after training.
    model.set_random_seed(eval_seed)
    result = evaluate(model, env, n_episodes, deterministic=deterministic)
    env.close()
    result.env = env_id or cfg.env
    result.knowledge = model.policy.knowledge_names if hasattr(model.policy, "knowledge_names") else []
    result.seed = eval_seed - EVAL_SEED_OFFSET
    result.goal_scale = cfg.goal_scale
    result.inner = inner
    if isinstance(save, str):  # the run's own evaluation: `train` owns it
        result.path = run_dir / f"{save}.json"
        result.path.write_text(json.dumps(result.to_dict(), indent=2))
    elif save:
        result.path = _write_new(run_dir, _eval_stem(result), result.to_dict())
    return result


def export_run(run_dir: str | Path, name: str, out: str | Path | None = None) -> Path:
    """Export a run's trained agent as knowledge (``kgrl knowledge export``); returns the artifact's path.

    :param out: the ``.kgrl`` file (default: ``NAME.kgrl`` in the current directory).
    """
    from kgrl.knowledge.learned import ARTIFACT_SUFFIX, export_agent, save_artifact

    run_dir = Path(run_dir)
    cfg = read_run_config(run_dir)
    # The knowledge's code is not needed to export the inner actor and the keys.
    model = load(run_dir / "model.zip", cfg.algo, device="cpu", allow_unbound=True)
    source = {"run_dir": str(run_dir), "env": cfg.env, "algo": cfg.algo, "kgrl_version": __version__}
    return save_artifact(export_agent(model, name, source), out or f"{name}{ARTIFACT_SUFFIX}")


@dataclasses.dataclass
class Explanation:
    """What :func:`explain_run` played and wrote."""

    traces: list[AttentionTrace]
    json_path: Path
    plot_path: Path
    animation_path: Path | None  # None where the env could not render
    note: str = ""  # why there is no animation


def explain_run(
    run_dir: str | Path,
    *,
    env_id: str | None = None,
    knowledge: list[str] | None = None,
    seed: int = 0,
    deterministic: bool = False,
    episodes: int = 1,
    animate: bool = True,
) -> Explanation:
    """Play episodes with a run's model and record the attention at every step (paper Figure 4).

    Writes ``RUN_DIR/attention.json`` (every episode's weights, actions, rewards and events),
    ``attention.png`` (one episode: its weights with the events marked; several: the mean weight at each
    step and its range) and, where the env renders, ``attention.gif``: the first episode's frames beside
    its weights. Where it cannot render (MuJoCo without an offscreen GL), the note says so.

    :param env_id: play on another env (its observations must have the trained layout).
    :param knowledge: explain with another knowledge set.
    :param seed: seed of the first episode (offset as evaluation seeds are, away from the training envs').
    :param episodes: episodes to play; the plot aggregates them.
    """
    from kgrl.explain import animate_trace, attention_trace, plot_trace, plot_traces, save_trace

    run_dir = Path(run_dir)
    cfg = read_run_config(run_dir)
    set_threads(cfg.threads)
    model = load(run_dir / "model.zip", cfg.algo, knowledge=knowledge, device=cfg.device)
    name = env_id or cfg.env
    traces: list[AttentionTrace] = []
    note = ""
    for i in range(max(episodes, 1)):
        render = animate and i == 0
        episode_seed = seed + i + EVAL_SEED_OFFSET
        env = make_env(env_spec(cfg, env_id), n_envs=1, seed=episode_seed, render_mode="rgb_array" if render else None)
        try:
            check_observation_space(model.observation_space, env.observation_space, cfg.env, name)
            try:
                traces.append(attention_trace(model, env, deterministic=deterministic, frames=render))
            except Exception as e:  # no renderer (e.g. MuJoCo without EGL/OSMesa): the plots alone
                if not render or isinstance(e, KgrlError):
                    raise
                fix = (
                    " (MuJoCo renders offscreen with MUJOCO_GL=osmesa PYOPENGL_PLATFORM=osmesa after "
                    "`apt-get install libosmesa6`, or MUJOCO_GL=egl on a GPU)"
                    if is_fetch(name)
                    else ""
                )
                reason = str(e).splitlines()[0][:160]
                note = f"no animation: {name} cannot render here ({type(e).__name__}: {reason}){fix}; "
                note += "wrote the plots alone"
                env.close()
                env = make_env(env_spec(cfg, env_id), n_envs=1, seed=episode_seed)
                traces.append(attention_trace(model, env, deterministic=deterministic))
        finally:
            env.close()
    png = run_dir / "attention.png"
    if len(traces) == 1:
        json_path = save_trace(traces[0], run_dir / "attention.json")
        plot = plot_trace(traces[0], png, title=f"{name}: attention over one episode")
    else:
        json_path = save_trace(traces, run_dir / "attention.json")
        plot = plot_traces(traces, png, title=f"{name}: attention over {len(traces)} episodes")
    gif = None
    if animate and traces[0].frames:
        caption = f"{name}, return {traces[0].episode_return:.2f}"
        gif = animate_trace(traces[0], run_dir / "attention.gif", title=caption)
    return Explanation(traces, json_path, plot, gif, note)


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
    kg += "" if result.inner else "_noinner"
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
