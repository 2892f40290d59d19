"""Inspecting a finished run: evaluate it, explain its choices, export its agent as knowledge.

A run that has not finished (no ``train.json``) may still be writing; these read only files written
whole: its ``model.zip`` once it has finished, or, when asked, its latest complete checkpoint.

Each function reads the run through :class:`~kgrl.experiments.run_dir.RunDir` and writes its results
there (or, for an export, where it is told). :func:`evaluate_model` evaluates a model already in hand,
as training does at its end; nothing here trains.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from stable_baselines3.common.base_class import BaseAlgorithm

from kgrl.envs import is_fetch, make_env
from kgrl.errors import ConfigError, KgrlError, RunDirError
from kgrl.evaluation import EvalResult, evaluate
from kgrl.experiments.build import (
    EVAL_SEED_OFFSET,
    check_observation_space,
    env_spec,
    eval_deterministic,
    set_threads,
)
from kgrl.experiments.checkpoints import Checkpoint, latest_checkpoint
from kgrl.experiments.config import RunConfig
from kgrl.experiments.run_dir import TRAIN_INFO, RunDir, as_run_dir, eval_stem
from kgrl.explain import AttentionTrace
from kgrl.loading import load
from kgrl.policies import policy_knowledge
from kgrl.policies.core import KnowledgeSetMixin
from kgrl.version import __version__


def evaluate_model(
    model: BaseAlgorithm,
    cfg: RunConfig,
    *,
    env_id: str | None = None,
    episodes: int | None = None,
    deterministic: bool | None = None,
    seed: int | None = None,
    inner: bool = True,
) -> EvalResult:
    """Evaluate ``model``, trained with ``cfg``, on envs of its own (seeds apart from training's).

    :param env_id: evaluate on another env than ``cfg.env`` (zero-shot); its observations must have
        the trained layout. The goal scale is ``cfg.envs.goal_scale``.
    :param episodes: default ``cfg.evaluation.eval_episodes``.
    :param deterministic: greedy or sampled actions; default as :func:`~kgrl.experiments.build.eval_deterministic`.
    :param seed: the evaluation's seed before its offset; default ``cfg.seed``.
    :param inner: whether ``model`` acts with its inner policy (recorded in the result; see
        :func:`evaluate_run` for leaving it out).
    """
    set_threads(cfg.compute.threads)
    n_episodes = episodes or cfg.evaluation.eval_episodes
    eval_seed = (cfg.seed if seed is None else seed) + EVAL_SEED_OFFSET
    env = make_env(env_spec(cfg, env_id), n_envs=min(n_episodes, 10), seed=eval_seed)
    try:
        check_observation_space(model.observation_space, env.observation_space, cfg.env, env_id or cfg.env)
        # Seed the policy's sampling too, so that `kgrl eval` reproduces the evaluation printed after training.
        model.set_random_seed(eval_seed)
        result = evaluate(
            model, env, n_episodes, deterministic=eval_deterministic(cfg) if deterministic is None else deterministic
        )
    finally:
        env.close()
    return dataclasses.replace(
        result,
        env=env_id or cfg.env,
        knowledge=[k.name for k in policy_knowledge(model.policy)],
        seed=eval_seed - EVAL_SEED_OFFSET,
        goal_scale=cfg.envs.goal_scale,
        inner=inner,
    )


def evaluate_run(
    run_dir: str | Path | RunDir,
    *,
    env_id: str | None = None,
    episodes: int | None = None,
    knowledge: list[str] | None = None,
    deterministic: bool | None = None,
    seed: int | None = None,
    goal_scale: float | None = None,
    inner: bool = True,
    model_file: str | Path | None = None,
    checkpoint: Checkpoint | None = None,
    save: bool = True,
    out: str | None = None,
) -> EvalResult:
    """Evaluate a run's model (optionally on another env, with another knowledge set).

    :param knowledge: evaluate with this knowledge set instead of the trained one.
    :param goal_scale: Fetch's goal range for this evaluation (paper Figure 7); default the run's.
    :param inner: act with the inner policy; ``False`` leaves it out and renormalises the weights over the
        knowledge (paper Table 2, "KG1+KG2").
    :param model_file: evaluate this saved model (a snapshot written during training) instead of the
        run's ``model.zip``.
    :param checkpoint: evaluate the model of this checkpoint (:func:`checkpoint_to_read`) instead: the way to
        evaluate a run that has not finished. Its result's name ends in ``_ckpt<frames>``.
    :param save: write the result into the run directory, in a file named after every setting that
        changes the result (env, knowledge, inner policy, goal scale, greedy or sampled, episodes, seed);
        an earlier result that differs is never replaced (a ``-2``, ``-3``, ... suffix is added).
    :param out: write the result under this stem instead (``RUN_DIR/OUT.json``, replaced if there):
        for callers that name their evaluations, as ``kgrl reproduce`` does.
    """
    run = as_run_dir(run_dir)
    cfg = run.read_config()
    if goal_scale is not None:
        cfg = cfg.replace(goal_scale=goal_scale)
    set_threads(cfg.compute.threads)
    path = model_file if model_file is not None else model_to_read(run, checkpoint)
    model = load(path, cfg.algo, knowledge=knowledge, device=cfg.compute.device)
    if not inner:
        if not isinstance(model.policy, KnowledgeSetMixin):
            raise ConfigError(f"this model has no inner policy to leave out (method {cfg.method}; only kgrl's has one)")
        try:
            model.policy.set_inner(False)
        except ValueError as e:
            raise ConfigError(f"{e}; give --knowledge with --no-inner") from e
    result = evaluate_model(
        model, cfg, env_id=env_id, episodes=episodes, deterministic=deterministic, seed=seed, inner=inner
    )
    if out is not None:
        return dataclasses.replace(result, path=run.write_eval(result.to_dict(), out))
    if save:
        stem = eval_stem(result) + (f"_ckpt{checkpoint.frames}" if checkpoint is not None else "")
        return dataclasses.replace(result, path=run.add_eval(result.to_dict(), stem))
    return result


def checkpoint_to_read(run_dir: str | Path | RunDir, which: str) -> Checkpoint:
    """The checkpoint ``--checkpoint WHICH`` names: ``latest``, the newest complete one.

    Checkpoints are written whole (into a temporary directory, then renamed), so one that is listed
    is complete even while its run goes on writing newer ones.

    :raises ConfigError: for another ``which``; :class:`RunDirError` if the run has no checkpoint.
    """
    run = as_run_dir(run_dir)
    if which != "latest":
        raise ConfigError(f"--checkpoint takes 'latest' (the newest complete checkpoint), got '{which}'")
    run.check_readable()
    last = latest_checkpoint(run.path)
    if last is None:
        raise RunDirError(f"run '{run}' has no complete checkpoint yet; wait for its first one, or train it")
    return last


def model_to_read(run: RunDir, checkpoint: Checkpoint | None) -> Path:
    """The model file to read: the checkpoint's if one is given, else the finished run's ``model.zip``.

    :raises RunDirError: if the run is unfinished (no ``train.json``) and no checkpoint is given: its
        files may still be being written, and its ``model.zip`` is not there yet.
    """
    if checkpoint is not None:
        return checkpoint.model
    if not run.train_info.is_file():  # (a finished run that lost its model.zip gets the loader's message)
        last = latest_checkpoint(run.path)
        then = (
            f"; read its latest checkpoint (frame {last.frames}) with --checkpoint latest"
            if last is not None
            else "; it has no checkpoint to read yet"
        )
        raise RunDirError(f"run '{run}' is unfinished (no {TRAIN_INFO}: it is still training, or it stopped){then}")
    return run.model


def export_run(run_dir: str | Path | RunDir, name: str, out: str | Path | None = None) -> Path:
    """Export a run's trained agent as knowledge (``kgrl knowledge export``); returns the artifact's path.

    :param out: the ``.kgrl`` file (default: ``NAME.kgrl`` in the current directory).
    """
    from kgrl.knowledge.learned import ARTIFACT_SUFFIX, save_artifact
    from kgrl.policies.export import export_agent

    run = as_run_dir(run_dir)
    cfg = run.read_config()
    # The knowledge's code is not needed to export the inner actor and the keys.
    model = load(model_to_read(run, None), cfg.algo, device="cpu", allow_unbound=True)
    source = {"run_dir": str(run.path), "env": cfg.env, "algo": cfg.algo, "kgrl_version": __version__}
    return save_artifact(export_agent(model, name, source), out or f"{name}{ARTIFACT_SUFFIX}")


@dataclasses.dataclass
class Explanation:
    """What :func:`explain_run` played and wrote."""

    traces: list[AttentionTrace]
    json_path: Path
    plot_path: Path
    animation_path: Path | None  # None where the env could not render
    note: str = ""  # why there is no animation


def _played(
    model: BaseAlgorithm, cfg: RunConfig, env_id: str | None, seed: int, deterministic: bool, render: bool
) -> tuple[AttentionTrace, str]:
    """One episode of ``model`` on the run's env (or ``env_id``) from ``seed``, with its frames where
    ``render``; and a note where it was asked to render and could not (the episode is played without)."""
    from kgrl.explain import attention_trace

    name = env_id or cfg.env
    env = make_env(env_spec(cfg, env_id), n_envs=1, seed=seed, render_mode="rgb_array" if render else None)
    try:
        check_observation_space(model.observation_space, env.observation_space, cfg.env, name)
        try:
            return attention_trace(model, env, deterministic=deterministic, frames=render), ""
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
    finally:
        env.close()
    return _played(model, cfg, env_id, seed, deterministic, render=False)[0], note


def explain_run(
    run_dir: str | Path | RunDir,
    *,
    env_id: str | None = None,
    knowledge: list[str] | None = None,
    seed: int = 0,
    deterministic: bool = False,
    episodes: int = 1,
    animate: bool = True,
    checkpoint: Checkpoint | None = None,
    gif_stride: int = 2,
    gif_size: int = 160,
    progress: bool = False,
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
    :param checkpoint: play the model of this checkpoint (:func:`checkpoint_to_read`): the way to explain a
        run that has not finished.
    :param gif_stride: the GIF shows every ``gif_stride``-th step (fewer frames, a smaller file).
    :param gif_size: the GIF's height in pixels.
    :param progress: show a progress bar while the GIF is written (where it has more than 50 frames).
    """
    from kgrl.explain import animate_trace, check_gif_options, plot_trace, plot_traces, save_trace

    if animate:  # before the episodes are played, not after
        check_gif_options(gif_stride, gif_size)
    run = as_run_dir(run_dir)
    cfg = run.read_config()
    set_threads(cfg.compute.threads)
    model = load(model_to_read(run, checkpoint), cfg.algo, knowledge=knowledge, device=cfg.compute.device)
    name = env_id or cfg.env
    traces: list[AttentionTrace] = []
    note = ""
    for i in range(max(episodes, 1)):
        trace, said = _played(model, cfg, env_id, seed + i + EVAL_SEED_OFFSET, deterministic, animate and i == 0)
        traces.append(trace)
        note = note or said
    png = run.attention("png")
    if len(traces) == 1:
        json_path = save_trace(traces[0], run.attention("json"))
        plot = plot_trace(traces[0], png, title=f"{name}: attention over one episode")
    else:
        json_path = save_trace(traces, run.attention("json"))
        plot = plot_traces(traces, png, title=f"{name}: attention over {len(traces)} episodes")
    gif = None
    if animate and traces[0].frames:
        caption = f"{name}, return {traces[0].episode_return:.2f}"
        gif = animate_trace(
            traces[0], run.attention("gif"), title=caption, stride=gif_stride, size=gif_size, progress=progress
        )
    return Explanation(traces, json_path, plot, gif, note)
