"""``kgrl``: train, evaluate and inspect knowledge-grounded RL agents.

kgrl train                       # PPO-KGRL on MiniGrid-DoorKey-5x5-v0 with the paper's three rules
kgrl train --env MiniGrid-Unlock-v0 --knowledge open_door --timesteps 300000
kgrl eval runs/MiniGrid-DoorKey-5x5-v0_ppo-kgrl_s0 --knowledge go_to_goal,open_door   # knowledge changed
kgrl eval runs/MiniGrid-DoorKey-5x5-v0_ppo-kgrl_s0 --env MiniGrid-Unlock-v0             # zero-shot
kgrl explain runs/MiniGrid-DoorKey-5x5-v0_ppo-kgrl_s0    # attention weights over one episode (Fig. 4)
kgrl knowledge list
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence
from typing import Any

from kgrl.errors import KgrlError

DEFAULT_ENV = "MiniGrid-DoorKey-5x5-v0"


def _knowledge_list(text: str) -> list[str]:
    """``a,b,c``; an empty string or ``none`` is the empty set."""
    if text.strip().lower() in ("", "none"):
        return []
    return [t.strip() for t in text.split(",") if t.strip()]


def _add_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train",
        help="train an agent, save it, evaluate it",
        description="Train PPO/A2C (or SAC) with or without knowledge. Settings come from the preset for "
        "the algo and env (src/kgrl/experiments/presets), then --config, then the flags below.",
    )
    p.add_argument("--env", default=None, help=f"Gymnasium env id (default {DEFAULT_ENV})")
    p.add_argument("--algo", choices=["ppo", "a2c", "sac"], default=None, help="algorithm (default ppo)")
    p.add_argument("--method", choices=["kgrl", "rl"], default=None, help="kgrl (default) or plain rl")
    p.add_argument(
        "--knowledge",
        type=_knowledge_list,
        default=None,
        help="comma-separated knowledge: registered names or module:function (default: the env's preset)",
    )
    p.add_argument("--timesteps", type=int, default=None, help="training frames (default: the preset's)")
    p.add_argument("--seed", type=int, default=None, help="random seed (default 0)")
    p.add_argument("--n-envs", type=int, default=None, help="parallel envs (default: the preset's)")
    p.add_argument("--view-size", type=int, default=None, help="MiniGrid agent view size (default 7)")
    p.add_argument("--goal-scale", type=float, default=None, help="Fetch goal-range scale (default 1)")
    p.add_argument(
        "--inner-sac",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="SAC-KGRL: also train the inner policy as its own SAC actor on every replay batch "
        "(kgrl's addition; the Fetch presets turn it on; --no-inner-sac is the paper's method)",
    )
    p.add_argument("--checkpoint-freq", type=int, default=None, help="save a checkpoint every N frames")
    p.add_argument("--eval-episodes", type=int, default=None, help="evaluation episodes after training (100)")
    p.add_argument("--out", default=None, help="run directory (default runs/ENV_ALGO-METHOD_sSEED)")
    p.add_argument("--device", default=None, help="torch device (default auto)")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default 1; 0: torch's default)")
    p.add_argument("--config", default=None, help="YAML file of settings (same keys as config.yaml)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier run in the same run directory")


def _add_eval(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "eval",
        help="evaluate a trained run",
        description="Evaluate RUN_DIR/model.zip; prints and saves (RUN_DIR/eval*.json) the mean and minimum "
        "return and the success rate.",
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
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--deterministic", dest="deterministic", action="store_true", default=None, help="greedy")
    mode.add_argument("--stochastic", dest="deterministic", action="store_false", help="sampled actions")


def _add_explain(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "explain",
        help="plot which knowledge the agent follows over one episode",
        description="Play one episode with RUN_DIR/model.zip and record the attention weight of the inner policy "
        "and of each knowledge at every step (paper Figure 4). Writes RUN_DIR/attention.json and attention.png.",
    )
    p.add_argument("run_dir", help="a directory written by `kgrl train`")
    p.add_argument("--env", default=None, help="play on another env")
    p.add_argument("--knowledge", type=_knowledge_list, default=None, help="explain with another knowledge set")
    p.add_argument("--seed", type=int, default=0, help="episode seed (default 0)")
    p.add_argument("--deterministic", action="store_true", help="greedy actions")


def _add_knowledge(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("knowledge", help="list the registered knowledge", description="Inspect knowledge.")
    ksub = p.add_subparsers(dest="knowledge_cmd", metavar="COMMAND")
    ksub.required = True
    ksub.add_parser("list", help="registered knowledge with a one-line description")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="kgrl",
        description="Knowledge-grounded RL on stable-baselines3 (Chiu et al., KGRL).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__,
    )
    parser.add_argument("--traceback", action="store_true", help="show the full traceback on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    _add_train(sub)
    _add_eval(sub)
    _add_explain(sub)
    _add_knowledge(sub)
    return parser


def cmd_train(args: argparse.Namespace) -> int:
    from kgrl.envs import check_env_id
    from kgrl.experiments.config import resolve_config
    from kgrl.experiments.runner import train, uses_inner_sac
    from kgrl.knowledge.base import resolve

    overrides: dict[str, Any] = {
        "method": args.method,
        "knowledge": args.knowledge,
        "timesteps": args.timesteps,
        "seed": args.seed,
        "n_envs": args.n_envs,
        "view_size": args.view_size,
        "goal_scale": args.goal_scale,
        "checkpoint_freq": args.checkpoint_freq,
        "eval_episodes": args.eval_episodes,
        "device": args.device,
        "threads": args.threads,
        "inner_sac": args.inner_sac,
    }
    cfg = resolve_config(
        env=args.env or (None if args.config else DEFAULT_ENV),
        algo=args.algo,
        config_file=args.config,
        overrides=overrides,
    )
    check_env_id(cfg.env)
    resolve(cfg.knowledge)
    kg = ", ".join(cfg.knowledge) if cfg.knowledge else "none"
    extra = " + inner_sac (--no-inner-sac for the paper's method)" if uses_inner_sac(cfg) else ""
    print(
        f"training {cfg.algo.upper()}-{cfg.method.upper()}{extra} on {cfg.env} for {cfg.timesteps} frames "
        f"(seed {cfg.seed}, {cfg.n_envs} envs, knowledge: {kg})"
    )
    run_dir, result = train(cfg, args.out, progress_bar=not args.no_progress, overwrite=args.overwrite)
    print(f"run directory: {run_dir}")
    print(result.summary())
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    from kgrl.experiments.runner import evaluate_run

    result = evaluate_run(
        args.run_dir,
        env_id=args.env,
        episodes=args.episodes,
        knowledge=args.knowledge,
        deterministic=args.deterministic,
        seed=args.seed,
        goal_scale=args.goal_scale,
    )
    print(result.summary())
    return 0


def cmd_explain(args: argparse.Namespace) -> int:
    from pathlib import Path

    import numpy as np

    from kgrl.envs import make_env
    from kgrl.experiments.runner import EVAL_SEED_OFFSET, check_observation_space, env_spec, read_run_config
    from kgrl.explain import attention_trace, plot_trace, save_trace
    from kgrl.loading import load

    run_dir = Path(args.run_dir)
    cfg = read_run_config(run_dir)
    model = load(run_dir / "model.zip", cfg.algo, knowledge=args.knowledge, device=cfg.device)
    env = make_env(env_spec(cfg, args.env), n_envs=1, seed=args.seed + EVAL_SEED_OFFSET)
    check_observation_space(model.observation_space, env.observation_space, cfg.env, args.env or cfg.env)
    trace = attention_trace(model, env, deterministic=args.deterministic)
    env.close()
    save_trace(trace, run_dir / "attention.json")
    png = plot_trace(trace, run_dir / "attention.png", title=f"{args.env or cfg.env}: attention over one episode")
    print(f"{len(trace.actions)} steps, return {trace.episode_return:.3f}")
    for name, w in trace.weights.items():
        print(f"  {name:<20} mean weight {np.mean(w):.3f}  max {np.max(w):.3f}")
    print(f"wrote {png} and {run_dir / 'attention.json'}")
    return 0


def cmd_knowledge(args: argparse.Namespace) -> int:
    from kgrl.knowledge import list_knowledge

    ks = list_knowledge()
    width = max(len(k.name) for k in ks)
    for k in ks:
        print(f"{k.name:<{width}}  {k.kind:<8}  {k.description}")
    return 0


def _one_line_warning(message: Warning | str, category: type[Warning], *_: Any, **__: Any) -> None:
    # Fresh keys for new knowledge are worth one line, not the source line that warned.
    print(f"warning: {message}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handlers = {"train": cmd_train, "eval": cmd_eval, "explain": cmd_explain, "knowledge": cmd_knowledge}
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _one_line_warning
            return handlers[args.command](args)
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
