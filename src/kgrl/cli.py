"""``kgrl``: train, evaluate and inspect knowledge-grounded RL agents.

kgrl train                       # PPO-KGRL on MiniGrid-DoorKey-5x5-v0 with the paper's three rules
kgrl train --env MiniGrid-Unlock-v0 --knowledge open_door --timesteps 300000
kgrl train --resume runs/MiniGrid-DoorKey-5x5-v0_ppo-kgrl_s0    # continue a killed run from its checkpoint
kgrl eval runs/MiniGrid-DoorKey-5x5-v0_ppo-kgrl_s0 --knowledge go_to_goal,open_door   # knowledge changed
kgrl eval runs/MiniGrid-DoorKey-5x5-v0_ppo-kgrl_s0 --env MiniGrid-Unlock-v0             # zero-shot
kgrl explain runs/MiniGrid-DoorKey-5x5-v0_ppo-kgrl_s0    # attention weights over one episode (Fig. 4)
kgrl knowledge list
kgrl knowledge export runs/MiniGrid-Unlock-v0_ppo-kgrl_s0_k-open_door --name unlock   # an agent as knowledge
kgrl knowledge convert old.kgrl --out unlock.kgrl     # a pickle-format artifact rewritten as data (trusted only)
kgrl train --env MiniGrid-DoorKey-8x8-v0 --knowledge unlock.kgrl,go_to_goal
kgrl eval runs/MiniGrid-DoorKey-5x5-v0_ppo-kgrl_s0 --knowledge get_key,open_door --no-inner   # Table 2

"""

from __future__ import annotations

import argparse
import contextlib
import sys
import warnings
from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING, Any

from kgrl.errors import ConfigError, KgrlError, TrainingInterrupted

if TYPE_CHECKING:  # the CLI imports the training stack only where a command needs it
    from pathlib import Path

    from kgrl.experiments.config import RunConfig
    from kgrl.reproduce.spec import Experiment, Task


class _Parser(argparse.ArgumentParser):
    """kgrl's parsers: no abbreviated flags (``--timestep`` is not ``--timesteps``), and an unknown flag gets
    its command's usage and the nearest flag's name."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def flags(self) -> list[str]:
        return [flag for action in self._actions for flag in action.option_strings if flag.startswith("--")]

    def unknown(self, extras: Sequence[str]) -> None:
        """Exit with the usage and an error naming ``extras``, with the nearest flag to each unknown one."""
        import difflib

        hints = []
        for arg in extras:
            if arg.startswith("--"):
                close = difflib.get_close_matches(arg.split("=", 1)[0], self.flags(), n=1, cutoff=0.6)
                if close:
                    hints.append(f"{arg.split('=', 1)[0]}: did you mean {close[0]}?")
        self.error(f"unrecognized arguments: {' '.join(extras)}" + (f" ({'; '.join(hints)})" if hints else ""))


def _non_negative(least: int) -> Any:
    """An argparse type: a whole number of at least ``least`` (argparse's message names the flag)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"takes a whole number, got '{text}'") from None
        if value < least:
            raise argparse.ArgumentTypeError(f"must be {'> 0' if least == 1 else '>= 0'}, got {value}")
        return value

    parse.__name__ = "int"  # argparse names the type in its messages
    return parse


# Counts a flag must give above 0 (or at least 0): refused by argparse, naming the flag, before any setting
# is resolved (RunConfig.validate refuses the same in a config file).
POSITIVE = ("timesteps", "n_envs", "eval_episodes", "eval_curve_episodes", "keep_checkpoints", "demo_steps")
NON_NEGATIVE = ("eval_every", "checkpoint_freq", "threads", "train_threads", "demo_batch_size")


def _environment_help() -> str:
    """The ``environment:`` section of ``kgrl --help``, with :mod:`kgrl.budget`'s numbers."""
    from kgrl.budget import ENV_VAR, MAX_EVAL_EPISODES, MAX_EVAL_POINTS, MAX_SEEDS

    return f"""
environment:
  {ENV_VAR}=N  a cap for tests and quick checks. Every training kgrl starts
      (kgrl train, make train, each cell of kgrl reproduce, the benchmarks that train)
      trains at most N frames (rounded up to a whole rollout), every evaluation plays
      at most {MAX_EVAL_EPISODES} episodes, a training evaluates itself at most {MAX_EVAL_POINTS} times after frame 0,
      and kgrl reproduce runs {MAX_SEEDS} seed per cell and records the sweep apart
      (sweeps/NAME_xSCALE_maxN.json); vec_env auto steps the envs in the training's
      own process, and a replay buffer holds at most N transitions. A command it
      caps says so in one line on stderr:
      "{ENV_VAR}=N caps this run at N frames, ..."
"""


def _knowledge_list(text: str) -> list[str]:
    """``a,b,c``, split at the commas outside brackets (``noisy(get_key,0.5),open_door`` is two); an empty
    string or ``none`` is the empty set."""
    from kgrl.knowledge.resolve import split_outside_brackets

    if text.strip().lower() in ("", "none"):
        return []
    return [t.strip() for t in split_outside_brackets(text) if t.strip()]


# The RunConfig fields that `kgrl train` takes as flags; their help comes from the fields themselves.
TRAIN_FLAGS = (
    "env",
    "algo",
    "profile",
    "method",
    "knowledge",
    "with_source_knowledge",
    "regulations",
    "timesteps",
    "seed",
    "n_envs",
    "vec_env",
    "view_size",
    "goal_scale",
    "time_feature",
    "ppo_semantics",
    "inner_sac",
    "handover",
    "shared_temperature",
    "attention_entropy",
    "entropy_of",
    "bc_coef",
    "demo_steps",
    "demo_batch_size",
    "demo_cache",
    "checkpoint_freq",
    "checkpoint_minutes",
    "keep_checkpoints",
    "eval_episodes",
    "eval_every",
    "eval_curve_episodes",
    "device",
    "threads",
    "train_threads",
    "compile",
)


def _add_config_flags(p: argparse.ArgumentParser, names: Sequence[str]) -> None:
    """One flag per :class:`RunConfig` field: type, choices and help from the field; default None (unset:
    the preset's value, or the config file's)."""
    from kgrl.experiments.config import SETTINGS, flag

    for name in names:
        _, f, hint = SETTINGS[name]
        default = f.metadata.get("default_text", f.default)
        kwargs: dict[str, Any] = {"default": None, "help": f"{f.metadata['help']} (default: {default})"}
        if hint is bool:
            kwargs["action"] = argparse.BooleanOptionalAction
        elif hint == list[str]:
            kwargs["type"] = _knowledge_list
            kwargs["metavar"] = "NAME,..."
            kwargs["help"] = "comma-separated " + kwargs["help"]
        elif name in POSITIVE or name in NON_NEGATIVE:
            kwargs["type"] = _non_negative(1 if name in POSITIVE else 0)
            kwargs["metavar"] = "N"
        else:
            kwargs["type"] = str if hint == (str | None) else hint
        if "choices" in f.metadata:
            kwargs["choices"] = f.metadata["choices"]
        p.add_argument(flag(name), dest=name, **kwargs)


def _add_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train",
        help="train an agent, save it, evaluate it",
        description="Train PPO/A2C (or SAC) with or without knowledge. Settings come from the preset for "
        "the algo and env (src/kgrl/experiments/presets), then --config, then the flags below.",
    )
    _add_config_flags(p, TRAIN_FLAGS)
    p.add_argument(
        "--out",
        default=None,
        help="run directory (default runs/ENV_ALGO-METHOD_sSEED, then _PROFILE for a profile other than kgrl, "
        "_k-NAMES for knowledge other than the preset's and _r-NAMES for regulations, NAMES joined by + in "
        "filename-safe characters, a long or ambiguous set shortened with a hash: different settings get "
        "different directories)",
    )
    p.add_argument(
        "--init",
        metavar="RUN_DIR",
        default=None,
        help="start from the agent of RUN_DIR and its settings (flags override them): with --knowledge, knowledge "
        "is added or removed, keys matched by name; the frame count starts at 0",
    )
    p.add_argument(
        "--resume",
        metavar="RUN_DIR",
        default=None,
        help="continue a killed or interrupted run from its last good checkpoint, with its own settings",
    )
    p.add_argument("--config", default=None, help="YAML file of settings (same keys as a run's config.yaml)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier run in the same run directory")


def _add_eval(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "eval",
        help="evaluate a trained run",
        description="Evaluate RUN_DIR/model.zip; prints the mean and minimum return and, where the env defines "
        "success (its is_success info, as Fetch's; MiniGrid's reward at the goal), the success rate (elsewhere "
        "none: success_rate is null in the JSON), and "
        "saves them as RUN_DIR/eval_<settings>.json, named after the env, knowledge, greedy or sampled actions, "
        "episodes, seed and goal scale. No earlier result is replaced (a different result under the same name "
        "gets a -2, -3, ... suffix), and the evaluation `kgrl train` wrote stays in RUN_DIR/eval.json.",
    )
    p.add_argument("run_dir", help="a directory written by `kgrl train`")
    p.add_argument("--env", default=None, help="evaluate on another env (zero-shot), e.g. MiniGrid-Unlock-v0")
    p.add_argument("--episodes", type=int, default=None, help="episodes (default: the run's, 100)")
    p.add_argument(
        "--knowledge",
        type=_knowledge_list,
        default=None,
        help="evaluate with this knowledge set instead (comma-separated; 'none' for no knowledge)",
    )
    p.add_argument("--seed", type=int, default=None, help="evaluation seed (default: the run's)")
    p.add_argument("--goal-scale", type=float, default=None, help="Fetch goal-range scale")
    p.add_argument(
        "--no-inner",
        dest="inner",
        action="store_false",
        help="leave the inner policy out: the weights are renormalised over the knowledge (Table 2, KG1+KG2)",
    )
    p.add_argument(
        "--checkpoint",
        choices=["latest"],
        default=None,
        help="read the run's latest complete checkpoint instead of its model.zip: the way to evaluate a run that is "
        "still training or was stopped",
    )
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--deterministic", dest="deterministic", action="store_true", default=None, help="greedy")
    mode.add_argument("--stochastic", dest="deterministic", action="store_false", help="sampled actions")


def _add_explain(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "explain",
        help="plot which knowledge the agent follows over one episode",
        description="Play one episode (or --episodes N) with RUN_DIR/model.zip and record the attention weight of "
        "the inner policy and of each knowledge at every step, and the episode's events (paper Figure 4). Writes "
        "RUN_DIR/attention.json, attention.png (events marked; several episodes: the mean weight and its range) "
        "and attention.gif (the first episode's frames beside its weights, where the env renders).",
    )
    p.add_argument("run_dir", help="a directory written by `kgrl train`")
    p.add_argument("--env", default=None, help="play on another env")
    p.add_argument("--knowledge", type=_knowledge_list, default=None, help="explain with another knowledge set")
    p.add_argument("--seed", type=int, default=0, help="seed of the first episode (default 0)")
    p.add_argument("--episodes", type=int, default=1, help="episodes to play; the plot aggregates them (default 1)")
    p.add_argument("--no-animation", action="store_true", help="the plot alone, no GIF")
    p.add_argument("--gif-stride", type=int, default=2, metavar="N", help="the GIF shows every Nth step (default 2)")
    p.add_argument("--gif-size", type=int, default=160, metavar="PX", help="the GIF's height in pixels (default 160)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar while the GIF is written")
    p.add_argument("--deterministic", action="store_true", help="greedy actions")
    p.add_argument(
        "--checkpoint",
        choices=["latest"],
        default=None,
        help="read the run's latest complete checkpoint instead of its model.zip: the way to explain a run that is "
        "still training or was stopped",
    )


def _add_knowledge(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("knowledge", help="list the registered knowledge", description="Inspect knowledge.")
    ksub = p.add_subparsers(dest="knowledge_cmd", metavar="COMMAND")
    ksub.required = True
    ksub.add_parser("list", help="registered knowledge with a one-line description")
    e = ksub.add_parser(
        "export",
        help="export a trained agent as knowledge for other agents",
        description="Write RUN_DIR's inner actor (features extractor and actor layers, not the critic), its "
        "learned knowledge keys and its observation and action spaces to a .kgrl file. Give the file's path "
        "wherever a knowledge name is accepted (kgrl train/eval/explain --knowledge, kgrl.load, policy kwargs).",
    )
    e.add_argument("run_dir", help="a directory written by `kgrl train` (method kgrl)")
    e.add_argument("--name", required=True, help="the exported agent's name (shown by kgrl; default file NAME.kgrl)")
    e.add_argument("--out", default=None, help="the .kgrl file to write (default NAME.kgrl here)")
    c = ksub.add_parser(
        "convert",
        help="rewrite a .kgrl file of the older pickle format as data (trusted files only)",
        description="Read OLD, a .kgrl file written by a kgrl whose artifacts were pickles, and write it in the "
        "format kgrl reads: tensors and a JSON description, no code. Reading OLD unpickles it, which runs any "
        "code the file carries: convert only files you trust (ones you exported yourself).",
    )
    c.add_argument("old", help="the pickle-format .kgrl file")
    c.add_argument("--out", required=True, help="the .kgrl file to write")


def _add_reproduce(sub: argparse._SubParsersAction) -> None:
    from kgrl.experiments.config import PROFILES
    from kgrl.reproduce.spec import EXPERIMENTS

    p = sub.add_parser(
        "reproduce",
        help="run an experiment of the paper (all its cells and seeds)",
        description="Train and evaluate every cell of a paper experiment (src/kgrl/reproduce/paper/NAME.yml, "
        "or a YAML file of the same form) on a local process pool or on Ray. Finished cells are skipped, "
        "interrupted ones resume from their last checkpoint, and a failed cell is reported without stopping the "
        "others. Ctrl-C or SIGTERM stops the sweep: each running cell writes a checkpoint first. Runs go "
        "under OUT/runs, one record per experiment under OUT/sweeps; `kgrl report OUT` makes "
        "the tables and figures. Before it starts it prints the frames left to train and a rough estimate of the "
        "time, at the frames/s of the runs already finished in OUT (measured on this machine), or, before any has "
        "finished, at round planning rates per worker (2,000 frames/s for PPO and A2C, 50 for SAC); it asks for "
        "no confirmation. The full experiments train millions of frames: hours to days on a few cores.",
    )
    p.add_argument("experiment", help=f"{', '.join(EXPERIMENTS)}, all, or an experiment YAML file")
    p.add_argument("--seeds", type=int, default=None, metavar="N", help="seeds per cell (default: the experiment's, 5)")
    p.add_argument(
        "--budget-scale",
        type=float,
        default=1.0,
        metavar="F",
        help="scale every training budget (and evaluation schedule and snapshot) by F for a quicker, smaller "
        "version; reports say so (default 1: the paper's protocol)",
    )
    p.add_argument("--only", default=None, metavar="PATTERN", help="only the cells whose id, env or label matches")
    p.add_argument("--workers", type=int, default=None, metavar="N", help="processes at a time (default: CPU count)")
    p.add_argument(
        "--ray",
        nargs="?",
        const="",
        default=None,
        metavar="ADDRESS",
        help="run the cells as Ray tasks, one CPU each: on a local Ray, or the cluster at ADDRESS (pip install "
        "'kgrl[ray]')",
    )
    p.add_argument(
        "--profile",
        choices=PROFILES,
        default="kgrl",
        help=", ".join(f"{name} ({what})" for name, what in PROFILES.items())
        + "; each profile's cells have run directories of their own, and their reports say which (default: kgrl)",
    )
    p.add_argument("--out", default="runs/reproduce", help="where the runs and sweep records go (runs/reproduce)")
    p.add_argument("--list", action="store_true", help="list the cells and their run directories; run nothing")
    p.add_argument("--no-progress", action="store_true", help="no live display")


def _add_report(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "report",
        help="tables and figures of the runs of `kgrl reproduce`",
        description="Read DIR/sweeps/*.json and the runs they name; write, per experiment, a Markdown report "
        "(tables in the paper's layout with the paper's values beside, frames to the threshold, the command, "
        "budget scale, seeds, machine and date) and its PNG figures (learning curves: the mean over seeds with "
        "a 95% bootstrap band).",
    )
    p.add_argument("dir", help="the --out of `kgrl reproduce` (runs/reproduce)")
    p.add_argument("--out", default=None, help="where the reports go (default DIR/report)")
    p.add_argument("--experiment", default=None, help="only this experiment's reports")


def _add_traceback(parser: argparse.ArgumentParser, top: bool) -> None:
    """``--traceback`` on ``parser`` and every command under it, so that it may come before or after the
    command (the error messages advise it): below the top, its default leaves the top's value alone."""
    parser.add_argument(
        "--traceback",
        action="store_true",
        default=False if top else argparse.SUPPRESS,
        help="show the full traceback on errors",
    )
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                _add_traceback(child, top=False)


def _command_parser(parser: argparse.ArgumentParser, args: argparse.Namespace) -> _Parser:
    """The parser of the (sub)command ``args`` ran: the one whose usage and flags an error should show."""
    path = [args.command, getattr(args, "knowledge_cmd", None)]
    for name in path:
        sub = next((a for a in parser._actions if isinstance(a, argparse._SubParsersAction)), None)
        if sub is None or name not in sub.choices:
            break
        parser = sub.choices[name]
    assert isinstance(parser, _Parser)
    return parser


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="kgrl",
        description="Knowledge-grounded RL on stable-baselines3 (Chiu et al., KGRL).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__ + _environment_help(),
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    _add_train(sub)
    _add_eval(sub)
    _add_explain(sub)
    _add_knowledge(sub)
    _add_reproduce(sub)
    _add_report(sub)
    _add_traceback(parser, top=True)
    return parser


def _resume_from_cli(args: argparse.Namespace) -> int:
    """``kgrl train --resume RUN_DIR``: the run's own settings, so any other setting given is refused."""
    from kgrl.experiments.config import flag
    from kgrl.experiments.runner import resume

    given = [flag(n) for n in TRAIN_FLAGS if getattr(args, n) is not None]
    given += [
        flag
        for flag, value in (("--out", args.out), ("--config", args.config), ("--init", args.init))
        if value is not None
    ]
    given += ["--overwrite"] if args.overwrite else []
    if given:
        raise ConfigError(f"--resume continues a run with its own config.yaml; leave out {', '.join(given)}")
    print(f"resuming {args.resume}")
    run_dir, result = resume(args.resume, progress_bar=not args.no_progress)
    _print_finish(run_dir, result)
    return 0


def _say_training(cfg: RunConfig) -> None:
    """The one line that says what is about to be trained, and how."""
    from kgrl.envs.factory import VEC_ENVS, resolve_vec_env
    from kgrl.experiments.build import uses_inner_sac
    from kgrl.experiments.methods import method_of
    from kgrl.experiments.runner import planned_frames

    kg = ", ".join(cfg.knowledge) if cfg.knowledge else "none"
    method = method_of(cfg)
    if not method.trains:
        print(f"BC on {cfg.env}: the knowledge combined ({'+'.join(cfg.knowledge)}) acts alone; nothing is trained")
    else:
        extra = " + inner_sac (--profile paper for the paper's method)" if uses_inner_sac(cfg) else ""
        extra += f" (profile {cfg.profile})" if cfg.profile != "kgrl" else ""
        frames = planned_frames(cfg)
        rounded = f"{cfg.timesteps:,} rounded up to whole rollouts; " if frames != cfg.timesteps else ""
        envs = cfg.envs
        vec = VEC_ENVS[resolve_vec_env(envs.vec_env, envs.n_envs)].__name__
        print(
            f"training {method.label(cfg.algo)}{extra} on {cfg.env} for {frames:,} frames ({rounded}"
            f"seed {cfg.seed}, {envs.n_envs} envs in {vec}, "
            f"knowledge: {kg})"
        )


def cmd_train(args: argparse.Namespace) -> int:
    from kgrl.envs import check_env_id, make_env
    from kgrl.experiments.build import check_algo_fits, env_spec
    from kgrl.experiments.config import DEFAULT_ENV, resolve_config
    from kgrl.experiments.methods import method_of
    from kgrl.experiments.run_dir import RunDir
    from kgrl.experiments.runner import capped, check_free, train
    from kgrl.knowledge.resolve import resolve

    if args.resume is not None:
        return _resume_from_cli(args)
    overrides: dict[str, Any] = {name: getattr(args, name) for name in TRAIN_FLAGS if name not in ("env", "algo")}
    base = None
    if args.init is not None:
        base = RunDir(args.init).read_config().flat()
        overrides["init_from"] = str(args.init)
    cfg = resolve_config(
        env=args.env or (None if args.config or base else DEFAULT_ENV),
        algo=args.algo,
        config_file=args.config,
        overrides=overrides,
        base=base,
        flags=[name for name in TRAIN_FLAGS if getattr(args, name) is not None],  # errors name them as typed
    )
    cfg = capped(cfg)  # KGRL_MAX_FRAMES, said aloud before the "training" line gives the frames
    check_env_id(cfg.env)
    resolve(cfg.knowledge)
    run = RunDir(args.out) if args.out else RunDir.default(cfg)
    if run.path.is_dir():  # a run there already, or its writer at work: said before the "training" line
        with run.writing():
            check_free(run, args.overwrite)
    # SAC's continuous actions, and a method's kind of actions: checked before the "training" line, on one env.
    if cfg.algo == "sac" or len(method_of(cfg).actions) < 2:
        env = make_env(env_spec(cfg), n_envs=1, seed=cfg.seed, vec_env="dummy")
        try:
            check_algo_fits(cfg, env.action_space)
        finally:
            env.close()
    _say_training(cfg)
    run_dir, result = train(cfg, args.out, progress_bar=not args.no_progress, overwrite=args.overwrite, init=args.init)
    _print_finish(run_dir, result)
    return 0


def _print_finish(run_dir: Any, result: Any) -> None:
    """The run's result, the files it wrote and the commands to run next."""
    import shlex

    from kgrl.experiments.methods import method_of
    from kgrl.experiments.run_dir import RunDir

    run = RunDir(run_dir)
    print(f"run directory: {run_dir}")
    attention = run.read_train_info().get("attention") or {}
    if attention:
        print("attention at the end of training: " + ", ".join(f"{n} {w:.3f}" for n, w in attention.items()))
    print(result.summary())
    files = [
        (run.model, "the trained agent"),
        (run.learning_curve, "the training return against frames"),
        (run.final_eval, "this evaluation"),
    ]
    for i, (path, what) in enumerate((path, what) for path, what in files if path.is_file()):
        print(f"{'wrote' if i == 0 else '':<5} {path}    # {what}")
    where = shlex.quote(str(run_dir))
    print(f"next: kgrl eval {where}    # evaluate again; --env or --knowledge to change them")
    if method_of(run.read_config()).attends:  # explain shows the attention's weights
        print(f"      kgrl explain {where}    # which knowledge the agent follows over one episode")


def _checkpoint_arg(args: argparse.Namespace, doing: str) -> Any:
    """The checkpoint ``--checkpoint`` names, said aloud (None without the flag)."""
    from kgrl.experiments.inspect import checkpoint_to_read
    from kgrl.experiments.run_dir import RunDir

    if args.checkpoint is None:
        return None
    ckpt = checkpoint_to_read(args.run_dir, args.checkpoint)
    state = "finished" if RunDir(args.run_dir).is_finished() else "unfinished"
    print(f"run {args.run_dir} is {state}: {doing} its checkpoint at frame {ckpt.frames} ({ckpt.path.name})")
    return ckpt


@contextlib.contextmanager
def _reading_run(args: argparse.Namespace, doing: str) -> Iterator[dict[str, Any]]:
    """The settings ``kgrl eval`` and ``kgrl explain`` share (the checkpoint ``--checkpoint`` names, env,
    knowledge, seed, greedy or not), for reading ``args.run_dir``. A model that cannot be read (cut short,
    corrupt) where the run has a checkpoint: the error says how to read that instead."""
    from kgrl.errors import RunDirError
    from kgrl.experiments.checkpoints import latest_checkpoint

    common = {
        "checkpoint": _checkpoint_arg(args, doing),
        "env_id": args.env,
        "knowledge": args.knowledge,
        "seed": args.seed,
        "deterministic": args.deterministic,
    }
    try:
        yield common
    except RunDirError as e:
        last = None
        if args.checkpoint is None and "--checkpoint" not in str(e):
            with contextlib.suppress(OSError, KgrlError):
                last = latest_checkpoint(args.run_dir)
        if last is None:
            raise
        raise RunDirError(f"{e}; or read its latest checkpoint (frame {last.frames}) with --checkpoint latest") from e


def cmd_eval(args: argparse.Namespace) -> int:
    from kgrl.experiments.inspect import evaluate_run

    with _reading_run(args, "evaluating") as common:
        result = evaluate_run(
            args.run_dir, **common, episodes=args.episodes, goal_scale=args.goal_scale, inner=args.inner
        )
    print(result.summary())
    print(f"wrote {result.path}")
    return 0


def cmd_explain(args: argparse.Namespace) -> int:
    import numpy as np

    from kgrl.experiments.inspect import explain_run

    with _reading_run(args, "explaining") as common:
        out = explain_run(
            args.run_dir,
            **common,
            episodes=args.episodes,
            animate=not args.no_animation,
            gif_stride=args.gif_stride,
            gif_size=args.gif_size,
            progress=not args.no_progress,
        )
    for i, trace in enumerate(out.traces):
        events = ", ".join(f"{what} at step {step}" for step, what in trace.events) or "no events"
        print(f"episode {i}: {len(trace.actions)} steps, return {trace.episode_return:.3f}; {events}")
        for reg in sorted({name for _, name in trace.regulated}):
            steps = [step for step, name in trace.regulated if name == reg]
            print(f"  regulation {reg} changed the choice at {len(steps)} steps: {', '.join(map(str, steps[:20]))}")
    for name in out.traces[0].weights:
        w = np.concatenate([t.weights[name] for t in out.traces])
        print(f"  {name:<20} mean weight {np.mean(w):.3f}  max {np.max(w):.3f}")
    if out.note:
        print(out.note)
    written = [p for p in (out.plot_path, out.animation_path, out.json_path) if p is not None]
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


def cmd_knowledge(args: argparse.Namespace) -> int:
    from kgrl.knowledge import list_knowledge

    if args.knowledge_cmd == "export":
        from kgrl.experiments.inspect import export_run

        path = export_run(args.run_dir, args.name, args.out)
        print(f"wrote {path}: use it as knowledge with --knowledge {path}")
        return 0
    if args.knowledge_cmd == "convert":
        from kgrl.knowledge.learned import convert_pickle_artifact

        print(
            f"warning: converting unpickles {args.old}, which runs any code the file carries; "
            "convert only files you trust",
            file=sys.stderr,
        )
        path = convert_pickle_artifact(args.old, args.out)
        print(f"wrote {path}: use it as knowledge with --knowledge {path}")
        return 0

    ks = list_knowledge()
    width = max(len(k.name) for k in ks)
    for k in ks:
        print(f"{k.name:<{width}}  {k.kind:<8}  {k.description}")
    return 0


def _reproduce_plan(args: argparse.Namespace, out: Path) -> list[tuple[Experiment, list[Task]]]:
    """Each experiment ``kgrl reproduce`` was asked for, with its tasks (``--only``'s cells)."""
    from kgrl.reproduce.spec import EXPERIMENTS, expand, load_experiment

    names = list(EXPERIMENTS) if args.experiment == "all" else [args.experiment]
    plan = []
    for exp in (load_experiment(n) for n in names):
        try:
            tasks = expand(
                exp, out, seeds=args.seeds, budget_scale=args.budget_scale, only=args.only, profile=args.profile
            )
            plan.append((exp, tasks))
        except KgrlError:
            if args.experiment != "all":
                raise  # with `all`, --only may match the cells of some experiments only
    if not plan:
        raise ConfigError(f"--only '{args.only}' matches no cell of any experiment")
    return plan


def cmd_reproduce(args: argparse.Namespace) -> int:
    import os
    from pathlib import Path

    from kgrl.budget import cap_seeds
    from kgrl.experiments.run_dir import exclusive
    from kgrl.reproduce.sweep import UNFINISHED, command_line, estimate, record_sweep, run_sweep

    out = Path(args.out)
    plan = _reproduce_plan(args, out)
    if args.list:
        for _exp, tasks in plan:
            for t in tasks:
                print(f"{t.name:<40} {t.env:<32} {t.overrides['timesteps']:>9,} frames  {t.run_dir}")
        return 0
    scale = "" if args.budget_scale == 1 else f", budget scale {args.budget_scale:g} (NOT the paper's protocol)"
    print(f"kgrl reproduce {args.experiment}: {sum(len(t) for _, t in plan)} tasks{scale}; runs in {out}")
    workers = args.workers or os.cpu_count() or 1
    all_tasks = [t for _, tasks in plan for t in tasks]
    print(estimate(all_tasks, workers).summary(workers), flush=True)
    outcomes, interrupted = [], False

    def record(outcomes: list, command: str | None = None) -> Path:
        # Each experiment's record: written first with the command, then again as each task ends, so a
        # sweep killed outright (SIGKILL, a machine shut down) still says what ran it and what finished.
        for exp, tasks in plan:
            seeds = cap_seeds(args.seeds or exp.seeds)
            path = record_sweep(out, exp, tasks, outcomes, args.budget_scale, seeds, command, args.profile)
        return path

    with exclusive(out, "sweep directory"):  # one sweep at a time records into OUT
        path = record([], command_line())
        try:
            outcomes = run_sweep(
                all_tasks,
                workers=workers,
                use_ray=args.ray is not None,
                ray_address=args.ray or None,
                progress=not args.no_progress,
                on_outcome=record,
            )
        except KeyboardInterrupt:  # the workers got it too: each writes a checkpoint and stops
            interrupted = True
        finally:  # what ran is recorded already, as each task ended, whatever stopped the sweep
            print(f"recorded {path.parent}; make the tables and figures with `kgrl report {out}`")
    failed = [o for o in outcomes if o.status in UNFINISHED]
    for o in failed:
        print(f"{o.status}: {o.task.name}: {o.error}", file=sys.stderr)
    if interrupted or any(o.status == "interrupted" for o in failed):
        print("interrupted: run the same command again to go on where it stopped", file=sys.stderr)
        return 130
    return 1 if failed else 0


def cmd_report(args: argparse.Namespace) -> int:
    from kgrl.reproduce.report import write_reports

    for path in write_reports(args.dir, args.out, experiment=args.experiment):
        print(f"wrote {path}")
    return 0


def _one_line_warning(message: Warning | str, category: type[Warning], *_: Any, **__: Any) -> None:
    # Fresh keys for new knowledge are worth one line, not the source line that warned.
    print(f"warning: {message}", file=sys.stderr)


def _import_from_cwd() -> None:
    """Let ``--knowledge my_rules:push`` find ``my_rules.py`` in the current directory, as ``python -m`` would:
    the console script puts only its own directory on the path. Appended, so that a local file cannot
    shadow an installed package."""
    import os

    cwd = os.getcwd()
    if cwd not in sys.path and "" not in sys.path:
        sys.path.append(cwd)


def main(argv: Sequence[str] | None = None) -> int:
    _import_from_cwd()
    parser = build_parser()
    args, extras = parser.parse_known_args(argv)
    if extras:  # after the command: its usage and the nearest flag, not the top-level usage
        _command_parser(parser, args).unknown(extras)
    handlers = {
        "train": cmd_train,
        "eval": cmd_eval,
        "explain": cmd_explain,
        "knowledge": cmd_knowledge,
        "reproduce": cmd_reproduce,
        "report": cmd_report,
    }
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _one_line_warning
            return handlers[args.command](args)
    except TrainingInterrupted as e:
        print(f"kgrl {args.command}: {e}", file=sys.stderr)
        return 130
    except KgrlError as e:
        if args.traceback:
            raise
        print(f"kgrl {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"kgrl {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
