"""Train one run, or resume it, into its run directory (:class:`~kgrl.experiments.run_dir.RunDir`).

A run trains with checkpoints (:mod:`kgrl.experiments.checkpoints`), saves its model, evaluates it
(:func:`~kgrl.experiments.inspect.evaluate_model`) and writes ``train.json`` last. The model comes from
:mod:`kgrl.experiments.build`; everything the run writes goes through its ``RunDir``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

from kgrl.atomic import write_whole
from kgrl.budget import cap_episodes, cap_eval_every, cap_frames
from kgrl.callbacks import AttentionLogger, EvalCurve, RunLogSchedule
from kgrl.envs import make_env
from kgrl.errors import (
    CheckpointError,
    CheckpointIncompatibleError,
    ConfigError,
    KgrlError,
    ObservationSpaceError,
    RunDirError,
    TrainingInterrupted,
    TrainingStopped,
)
from kgrl.evaluation import EvalResult
from kgrl.experiments.build import (
    CURVE_SEED_OFFSET,
    algo_class_for,
    algo_kwargs_for,
    build_model,
    check_knowledge_fits,
    env_spec,
    eval_deterministic,
    resume_kwargs,
    set_threads,
    training_env_spec,
)
from kgrl.experiments.checkpoints import (
    Checkpoint,
    RunCheckpoints,
    check_format,
    check_model,
    clear_checkpoints,
    incompatible,
    incomplete_checkpoints,
    latest_checkpoint,
    list_checkpoints,
    load_env_state,
    load_log_state,
    load_rng_state,
    restore_buffer,
    set_aside,
    set_aside_checkpoints,
    write_checkpoint,
)
from kgrl.experiments.config import RunConfig
from kgrl.experiments.inspect import evaluate_model
from kgrl.experiments.methods import method_of
from kgrl.experiments.run_dir import FINAL_EVAL, RunDir, as_run_dir
from kgrl.experiments.run_log import csv_rows, run_logger
from kgrl.loading import load
from kgrl.progress import FrameProgress, frames_per_step, frames_to_reach
from kgrl.rng import set_rng_state
from kgrl.version import __version__

LOG_INTERVALS = {"ppo": 1, "a2c": 100}  # SB3's learn() defaults: rollouts between two log rows


def planned_frames(cfg: RunConfig) -> int:
    """The frame count a run of ``cfg`` ends at: its budget rounded up to whole rollouts (PPO, A2C) or
    ``train_freq`` steps of every env (SAC), as SB3 trains them."""
    if cfg.timesteps <= 0:
        return 0
    return frames_to_reach(
        cfg.timesteps, frames_per_step(algo_class_for(cfg), cfg.envs.n_envs, cfg.algorithm.algo_kwargs)
    )


def capped(cfg: RunConfig) -> RunConfig:
    """``cfg`` under ``KGRL_MAX_FRAMES`` (:mod:`kgrl.budget`): its frames, evaluations and SAC-BC
    demonstration steps capped; ``cfg`` itself where nothing is capped."""
    timesteps = cap_frames(cfg.timesteps)
    changes = {
        "timesteps": timesteps,
        "eval_every": cap_eval_every(cfg.evaluation.eval_every, timesteps),
        "demo_steps": cap_frames(cfg.extras.demo_steps),
        "eval_episodes": cap_episodes(cfg.evaluation.eval_episodes),
        "eval_curve_episodes": cap_episodes(cfg.evaluation.eval_curve_episodes),
    }
    changed = {k: v for k, v in changes.items() if cfg.get(k) != v}
    return cfg.replace(**changed) if changed else cfg


def train(
    cfg: RunConfig,
    run_dir: str | Path | RunDir | None = None,
    progress_bar: bool = True,
    overwrite: bool = False,
    callbacks: Sequence[BaseCallback] = (),
    init: str | Path | None = None,
) -> tuple[Path, EvalResult]:
    """Train, save, evaluate and plot one run. Returns the run directory and the evaluation.

    Checkpoints are written as training goes (``checkpoint_minutes``, ``checkpoint_freq``);
    :func:`resume` continues a run that was killed. Ctrl-C or SIGTERM writes a checkpoint and stops
    (:class:`~kgrl.errors.TrainingInterrupted`); a knowledge function that fails stops the run with
    :class:`~kgrl.errors.TrainingStopped`, its checkpoints intact.

    :param run_dir: default ``runs/ENV_ALGO-METHOD_sSEED``.
    :param overwrite: replace the results of an earlier run in ``run_dir`` (otherwise an error).
    :param callbacks: more SB3 callbacks for ``learn`` (after the runner's own checkpoints).
    :param init: start from the agent of this run directory instead of a fresh one, with ``cfg``'s
        knowledge set: keys are matched by name (new names get fresh keys, removed ones are dropped),
        every other parameter and the optimizer's state carry over. The frame count starts at 0.
    """
    run = as_run_dir(run_dir) if run_dir else RunDir.default(cfg)
    cfg = capped(cfg)
    if init is not None and Path(init).resolve() == run.path.resolve():
        raise RunDirError(f"--init reads '{init}'; write the new run elsewhere (--out)")
    if run.path.is_dir():  # before building anything, for a quick answer; a writer at work is named first
        with run.writing():
            check_free(run, overwrite)
    set_threads(cfg.compute.threads)
    env = make_env(training_env_spec(cfg), n_envs=cfg.envs.n_envs, seed=cfg.seed, vec_env=cfg.envs.vec_env)
    with contextlib.ExitStack() as lock:
        try:
            model = build_model(cfg, env) if init is None else init_model(cfg, RunDir(init), env)
            check_knowledge_fits(model, cfg)  # before anything is written
            lock.enter_context(run.writing())  # one writer from here to train.json
            check_free(run, overwrite)  # again: another process may have written it meanwhile
        except Exception:
            env.close()
            raise
        if overwrite:
            kept = clear_checkpoints(run.path)
            run.clear()
            if kept:  # set aside, perhaps under other package versions: never deleted without the user
                warnings.warn(
                    f"--overwrite kept {len(kept)} checkpoint(s) set aside as unreadable in '{run.checkpoints}' "
                    f"({kept[0].name}, ...); delete them yourself once you are sure they are not needed",
                    stacklevel=2,
                )
        run.start(cfg)
        model.set_logger(run_logger(run))
        return _learn_and_finish(cfg, run, model, env, progress_bar, callbacks, resumed_from=None)


def check_free(run: RunDir, overwrite: bool) -> None:
    """Raise :class:`RunDirError` if ``run`` holds a run that ``train`` would replace without ``overwrite``."""
    if overwrite:
        return
    if run.is_finished():
        raise RunDirError(
            f"run directory '{run}' already holds a trained model; choose another --out, or pass --overwrite"
        )
    last = latest_checkpoint(run.path)
    if last is not None:
        raise RunDirError(
            f"run directory '{run}' holds an unfinished run (checkpoint at frame {last.frames}); continue it with "
            f"`kgrl train --resume {run}`, or pass --overwrite to start again"
        )


def init_model(cfg: RunConfig, init: RunDir, env: Any) -> BaseAlgorithm:
    """The agent of run ``init``, with ``cfg``'s knowledge set and seed, to train on ``env`` (``--init``)."""
    init_cfg = init.read_config()
    if init_cfg.algo != cfg.algo or method_of(init_cfg) is not method_of(cfg):
        raise ConfigError(
            f"--init {init} is a {init_cfg.algo}-{init_cfg.method} run; this run is {cfg.algo}-{cfg.method}: "
            "give the same --algo and --method"
        )
    mine = {k: v for k, v in cfg.head.policy_kwargs.items() if k != "knowledge"}
    theirs = {k: v for k, v in init_cfg.head.policy_kwargs.items() if k != "knowledge"}
    if mine != theirs:
        changed = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
        raise ConfigError(
            f"--init {init}: the network is the init run's, so policy_kwargs cannot change ({', '.join(changed)}); "
            "leave them as they were, or train a new agent"
        )
    # Only a policy that attends over its knowledge by name takes another set; the others keep their own.
    knowledge = cfg.knowledge if method_of(cfg).attends else None
    algo_kwargs = algo_kwargs_for(cfg, env)
    try:
        # The new run's training settings (learning rate, rollout length, ...) replace the saved ones.
        model = load(init.model, init_cfg.algo, knowledge=knowledge, env=env, device=cfg.compute.device, **algo_kwargs)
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
    run_dir: str | Path | RunDir, progress_bar: bool = True, callbacks: Sequence[BaseCallback] = ()
) -> tuple[Path, EvalResult]:
    """Continue a run that was killed or interrupted from its last good checkpoint, to its frame count.

    ``progress.csv`` goes on where the checkpoint left it (no duplicated and no missing rows). TensorBoard
    shows the same curve: the resumed writer purges the steps after the checkpoint, but the event files of
    a killed run keep them on disk, so a tool that reads the raw events sees those steps twice.
    A damaged checkpoint (changed, truncated, without a valid manifest) is set aside for the one before it,
    with a warning. A whole checkpoint that names a class the packages here do not have (other versions)
    stops the resume with one line naming the packages that differ, and every checkpoint stays in place.
    Where the env's state was saved (MiniGrid), the resumed run repeats what the uninterrupted run would
    have done; where it could not be (Fetch's MuJoCo envs rebuild themselves on unpickling), the envs
    start fresh episodes and HER's last, unfinished episode is cut.
    """
    run = as_run_dir(run_dir)
    cfg = capped(run.read_config())
    with run.writing():  # one writer from here to train.json
        return _resume_locked(run, cfg, progress_bar, callbacks)


def _resume_locked(
    run: RunDir, cfg: RunConfig, progress_bar: bool, callbacks: Sequence[BaseCallback]
) -> tuple[Path, EvalResult]:
    if run.is_finished():
        raise RunDirError(f"run '{run}' has finished (model.zip and train.json are there): nothing to resume")
    found = list_checkpoints(run.path)
    for path in incomplete_checkpoints(run.path):
        warnings.warn(f"'{path}' has no valid manifest (a write that was killed, or damage): skipped", stacklevel=2)
    if not found:
        aside = set_aside_checkpoints(run.path)
        kept = (
            f"; {len(aside)} checkpoint(s) set aside as unreadable are kept in '{run.checkpoints}' ({aside[-1].name}): "
            "if they were set aside under other package versions, rename one back to ckpt-<frames> and resume"
            if aside
            else ""
        )
        raise RunDirError(
            f"run '{run}' has no complete checkpoint to resume from{kept}; or start it again with "
            "`kgrl train --overwrite`"
        )
    set_threads(cfg.compute.threads)
    errors = []
    for ckpt in reversed(found):
        check_format(ckpt, run.path)  # an older format is refused, not set aside: its checkpoints stay as they are
        try:
            model, env = _restore(cfg, run, ckpt)
        except CheckpointIncompatibleError as e:  # not damage: every checkpoint stays where it is
            raise CheckpointIncompatibleError(
                f"cannot resume '{run}': {e}; its checkpoints are left as they are: resume again once that is done"
            ) from e
        except (CheckpointError, RunDirError) as e:
            errors.append(f"frame {ckpt.frames}: {e}")
            aside = set_aside(ckpt)  # kept, but out of the way of the checkpoints the resumed run writes
            warnings.warn(
                f"checkpoint at frame {ckpt.frames} cannot be read ({e}); moved to {aside.name}, trying an older one",
                stacklevel=2,
            )
            continue
        return _learn_and_finish(cfg, run, model, env, progress_bar, callbacks, resumed_from=ckpt)
    raise RunDirError(f"no checkpoint of '{run}' can be read: {'; '.join(errors)}")


def _restore(cfg: RunConfig, run: RunDir, ckpt: Checkpoint) -> tuple[BaseAlgorithm, Any]:
    """The model and env of a checkpoint, with the log continued and the random states restored."""
    manifest = ckpt.manifest
    env_state = ckpt.env_state is not None
    if ckpt.env_state is not None:
        env = load_env_state(ckpt)
    else:
        env = make_env(training_env_spec(cfg), n_envs=cfg.envs.n_envs, seed=cfg.seed, vec_env=cfg.envs.vec_env)
    check_model(ckpt)  # SB3 cloudpickles some of the model: the same checks as env.pkl's, before it loads
    try:
        # force_reset=False keeps the observation the run stopped at (SB3 would reset the env on load).
        model = load(
            ckpt.model, cfg.algo, env=env, device=cfg.compute.device, force_reset=not env_state, **resume_kwargs(cfg)
        )
    except (ImportError, AttributeError) as e:  # a class its pickle names is not here: other package versions
        _close_quietly(env)
        raise incompatible(ckpt, ckpt.model.name, e) from e
    if ckpt.replay_buffer.is_file():
        restore_buffer(model, ckpt, truncate_last_trajectory=not env_state)  # type: ignore[arg-type]
    logger = run_logger(run, resume_rows=int(manifest.get("log_rows", 0)), resume_step=ckpt.frames)
    pending = load_log_state(ckpt.log_state)
    logger.name_to_value.update(pending["name_to_value"])
    logger.name_to_count.update(pending["name_to_count"])
    logger.name_to_excluded.update(pending["name_to_excluded"])
    model.set_logger(logger)
    set_rng_state(load_rng_state(ckpt.rng), model)  # last: nothing above may draw from it
    return model, env


def eval_curve(cfg: RunConfig, run: RunDir, resumed_at: int | None) -> EvalCurve:
    """The evaluation during training that ``cfg.evaluation.eval_every`` asks for (``RUN_DIR/evaluations.jsonl``)."""
    episodes = cfg.evaluation.eval_curve_episodes
    return EvalCurve(
        lambda: make_env(env_spec(cfg), n_envs=min(episodes, 10), seed=cfg.seed + CURVE_SEED_OFFSET),
        run.evaluations,
        every=cfg.evaluation.eval_every,
        episodes=episodes,
        deterministic=eval_deterministic(cfg),
        resumed_at=resumed_at,
    )


def _learn_and_finish(
    cfg: RunConfig,
    run: RunDir,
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
            run.path,
            log_rows=csv_rows(m.logger),
            keep=cfg.checkpoints.keep_checkpoints,
            version=__version__,
            extra={"train_seconds": seconds_before + time.perf_counter() - start},
        )

    checkpoints = RunCheckpoints(
        write, every_frames=cfg.checkpoints.checkpoint_freq, every_minutes=cfg.checkpoints.checkpoint_minutes
    )
    attention = AttentionLogger()  # rollout/weight/<name>; nothing to log for method rl
    learn_callbacks, learn_kwargs = _learn_callbacks(cfg, run, model, progress_bar, resumed_from, seconds_before)
    learn_callbacks = [checkpoints, attention, *learn_callbacks]
    try:
        with _stop_on_signals(checkpoints):
            model.learn(
                max(cfg.timesteps - (model.num_timesteps if resumed_from else 0), 0),
                callback=CallbackList([*learn_callbacks, *callbacks]),
                reset_num_timesteps=resumed_from is None,
                **learn_kwargs,
            )
    except CheckpointError:
        raise
    except KgrlError as e:  # a knowledge function failed in the middle of training
        last = checkpoints.last or latest_checkpoint(run.path)
        where = f"from the checkpoint at frame {last.frames}" if last else "(no checkpoint was written)"
        raise TrainingStopped(
            f"training stopped at frame {model.num_timesteps}: {e}. Once that is fixed, resume {where} with "
            f"`kgrl train --resume {run}`"
        ) from e
    finally:
        model.logger.close()
        if checkpoints.stopped or sys.exc_info()[0] is not None:
            _close_quietly(env)  # a broken env must not hide the error that stopped the run
    if checkpoints.stopped:
        frames = checkpoints.last.frames if checkpoints.last else model.num_timesteps
        raise TrainingInterrupted(
            f"interrupted: checkpoint written at frame {frames} of {cfg.timesteps}; continue with "
            f"`kgrl train --resume {run}`"
        )
    train_seconds = seconds_before + time.perf_counter() - start
    _close_quietly(env)
    return _finish(cfg, run, model, train_seconds, resumed_from, attention.last)


def _learn_callbacks(
    cfg: RunConfig,
    run: RunDir,
    model: BaseAlgorithm,
    progress_bar: bool,
    resumed_from: Checkpoint | None,
    seconds_before: float,
) -> tuple[list[BaseCallback], dict[str, Any]]:
    """What ``model.learn`` is called with besides the checkpoints and the attention's log: the run's clock
    and log schedule where it resumes, the evaluation curve, the progress bar; and its keyword arguments."""
    callbacks: list[BaseCallback] = []
    kwargs: dict[str, Any] = {}
    if resumed_from is not None:
        callbacks.append(_RunClock(seconds_before))
    if isinstance(model, OnPolicyAlgorithm):
        # SB3 counts log intervals from each learn() call; a resumed run would log at other frames.
        # Count them from the run's start instead (and log time/iterations for the whole run).
        callbacks.append(RunLogSchedule(LOG_INTERVALS.get(cfg.algo, 1)))
        kwargs["log_interval"] = None
    if cfg.evaluation.eval_every:
        callbacks.append(eval_curve(cfg, run, resumed_from.frames if resumed_from else None))
    if progress_bar and planned_frames(cfg):
        callbacks.append(FrameProgress(planned_frames(cfg)))
    return callbacks, kwargs


def _finish(
    cfg: RunConfig,
    run: RunDir,
    model: BaseAlgorithm,
    train_seconds: float,
    resumed_from: Checkpoint | None,
    attention: dict[str, float],
) -> tuple[Path, EvalResult]:
    """Save, plot and evaluate the trained model, then mark the run finished."""
    # model.zip is written whole (to a temporary file, renamed); train.json, written last, marks the run
    # finished: a run stopped before it resumes from its checkpoints.
    save_whole(model, run.model)
    from kgrl.plots import plot_learning_curve

    plot_learning_curve(run.progress, run.learning_curve, title=f"{cfg.env} {cfg.algo}-{cfg.method}")
    result = evaluate_model(model, cfg)
    result = dataclasses.replace(result, path=run.write_eval(result.to_dict(), FINAL_EVAL))
    run.finish(
        {
            "timesteps": int(model.num_timesteps),
            "seconds": train_seconds,
            "fps": model.num_timesteps / train_seconds,
            "resumed_from": resumed_from.frames if resumed_from else None,
            "attention": attention,  # mean weights over the last rollout (or replay states)
        }
    )
    return run.path, result


class _RunClock(BaseCallback):
    """Count SB3's ``time/time_elapsed`` and ``time/fps`` from the run's start, not the resume's: the clock
    starts ``seconds`` back, and the frames from 0."""

    def __init__(self, seconds: float):
        super().__init__()
        self.seconds = seconds

    def _on_training_start(self) -> None:
        # SB3's learn() sets both just before this callback (BaseAlgorithm._setup_learn).
        self.model.start_time -= int(self.seconds * 1e9)
        self.model._num_timesteps_at_start = 0

    def _on_step(self) -> bool:
        return True


def save_whole(model: BaseAlgorithm, path: Path) -> None:
    """``model.save(path)`` written whole (:func:`kgrl.atomic.write_whole`): a kill leaves the old file or the
    new one, never half of one; a link at ``path`` is refused, not written through."""
    write_whole(path, model.save)  # SB3's save takes an open binary file as well as a path


def _close_quietly(env: Any) -> None:
    try:
        env.close()
    except (OSError, EOFError) as e:  # e.g. a SubprocVecEnv whose workers are gone
        warnings.warn(f"closing the env failed ({type(e).__name__}: {e})", stacklevel=2)


# A terminal's Ctrl-C sends SIGINT; `kill`, and a job scheduler at its time limit, send SIGTERM. Both ask
# for the same clean stop, so a run or a sweep stopped either way resumes from the checkpoint it wrote.
STOP_SIGNALS = {signal.SIGINT: "Ctrl-C", signal.SIGTERM: "SIGTERM"}
_held_stop: list[str] = []  # a stop signal that came outside training, in a process that defers them


def defer_stop_signals() -> None:
    """For a process that runs one training after another (a sweep's worker): a stop signal that comes
    outside training does not kill the process; it is held, and the next training stops at its first
    rollout start (:func:`stop_held` tells whether one came)."""

    def hold(signum: int, frame: Any) -> None:
        _held_stop.append(STOP_SIGNALS[signal.Signals(signum)])

    for s in STOP_SIGNALS:
        signal.signal(s, hold)


def stop_held() -> str | None:
    """The name of the stop signal :func:`defer_stop_signals` held, or None."""
    return _held_stop[0] if _held_stop else None


# What a stop signal does by default, where it comes a second time: Ctrl-C raises KeyboardInterrupt, SIGTERM
# ends the process.
_DEFAULT_ACTION = {signal.SIGINT: signal.default_int_handler, signal.SIGTERM: signal.SIG_DFL}


@contextlib.contextmanager
def stop_signals_ask(on_first: Callable[[str], None], signals: Iterable[int] = tuple(STOP_SIGNALS)) -> Iterator[None]:
    """While inside, the first of ``signals`` asks for a clean stop: ``on_first(name)`` is called (``"Ctrl-C"``,
    ``"SIGTERM"``), and the same signal a second time does what it does by default, now (a second Ctrl-C raises
    KeyboardInterrupt, a second SIGTERM ends the process), whatever handler was there before: inside a sweep's
    worker that handler holds signals (:func:`defer_stop_signals`), and a second one must not be held. A run
    and a sweep stop the same way through it. On leaving, the handlers found are back. Outside the main thread,
    where no handler can be set, it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        signal.signal(signum, _DEFAULT_ACTION[signum])
        on_first(STOP_SIGNALS[signal.Signals(signum)])

    previous = {s: signal.signal(s, handler) for s in signals}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


@contextlib.contextmanager
def _stop_on_signals(checkpoints: RunCheckpoints) -> Iterator[None]:
    """The first Ctrl-C or SIGTERM asks for a checkpoint and a stop at the next rollout start; a second
    one of the same signal stops now."""

    def ask(name: str) -> None:
        print(
            f"\n{name}: writing a checkpoint at the next rollout start, then stopping ({name} again: now)",
            file=sys.stderr,
        )
        checkpoints.request_stop()

    with stop_signals_ask(ask):
        if stop_held():
            checkpoints.request_stop()
        yield
