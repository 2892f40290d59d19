"""Sample efficiency: training frames until the mean evaluation return reaches a threshold.

For each env, method (``kgrl``: PPO-KGRL with the preset's knowledge; ``rl``: plain PPO) and seed, train
with the ppo preset, evaluate every ``--eval-every`` frames on ``--eval-episodes`` episodes (sampled
actions, as ``kgrl eval`` does for discrete actions) and stop once the mean return is >= ``--threshold``
and a confirmation on ``--confirm-episodes`` episodes agrees, or at ``--max-frames`` (paper: PPO capped
at 3M frames). Progress is appended to a JSON-lines log as it happens, so a long run can be read while
it goes.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from benchmarks.common import add_output_arguments, machine_info, median, print_table, set_threads, write_result
from kgrl.budget import cap_frames

DEFAULT_ENVS = ("MiniGrid-Unlock-v0", "MiniGrid-DoorKey-5x5-v0", "MiniGrid-DoorKey-8x8-v0")
METHODS = ("kgrl", "rl")


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    add_output_arguments(p)
    p.add_argument("--envs", nargs="+", default=list(DEFAULT_ENVS), help="env ids")
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS, help="kgrl and/or rl")
    p.add_argument("--seeds", type=int, default=3, help="number of seeds (0, 1, ...)")
    p.add_argument("--seed-offset", type=int, default=0, help="first seed")
    p.add_argument(
        "--max-frames", type=int, default=3_000_000, help="frame cap per run (paper: 3M; KGRL_MAX_FRAMES caps it)"
    )
    p.add_argument("--eval-every", type=int, default=25_000, help="evaluate every N training frames")
    p.add_argument("--eval-episodes", type=int, default=30, help="episodes per periodic evaluation")
    p.add_argument("--confirm-episodes", type=int, default=100, help="episodes to confirm the threshold")
    p.add_argument("--threshold", type=float, default=0.9, help="mean evaluation return to reach")
    p.add_argument("--log", type=Path, default=None, help="JSON-lines progress log (default under bench-results/)")
    p.add_argument(
        "--knowledge",
        nargs="+",
        default=None,
        help="method kgrl: this knowledge set instead of the preset's (names, module:function, exported .kgrl "
        "agents: the paper's Figure 5 reuse runs)",
    )


def _evaluate(model: Any, env_id: str, seed: int, episodes: int) -> float:
    from kgrl.envs import make_env
    from kgrl.evaluation import evaluate
    from kgrl.experiments.build import EVAL_SEED_OFFSET

    env = make_env(env_id, n_envs=min(episodes, 10), seed=seed + EVAL_SEED_OFFSET)
    try:
        return evaluate(model, env, episodes, deterministic=False).mean_return
    finally:
        env.close()


def run_one(env_id: str, method: str, seed: int, args: argparse.Namespace, log: Path) -> dict[str, Any]:
    """Train one (env, method, seed) until the threshold is confirmed or the cap; return its record."""
    from benchmarks.common import build
    from kgrl.policies import policy_knowledge

    model = build(env_id, method, seed=seed, knowledge=args.knowledge if method == "kgrl" else None)
    curve: list[tuple[int, float]] = []
    reached: int | None = None
    confirmed: float | None = None
    start = time.perf_counter()
    while model.num_timesteps < args.max_frames:
        chunk = min(args.eval_every, args.max_frames - model.num_timesteps)
        model.learn(chunk, reset_num_timesteps=False)
        frames = int(model.num_timesteps)
        ret = _evaluate(model, env_id, seed, args.eval_episodes)
        curve.append((frames, ret))
        event: dict[str, Any] = {"env": env_id, "method": method, "seed": seed, "frames": frames}
        if method == "kgrl" and args.knowledge:
            event["knowledge"] = args.knowledge
        event.update(mean_return=ret, episodes=args.eval_episodes, elapsed_s=round(time.perf_counter() - start, 1))
        if ret >= args.threshold:
            confirmed = _evaluate(model, env_id, seed, args.confirm_episodes)
            event["confirm_return"], event["confirm_episodes"] = confirmed, args.confirm_episodes
            if confirmed >= args.threshold:
                reached = frames
        with log.open("a") as f:
            f.write(json.dumps(event) + "\n")
        print(json.dumps(event), flush=True)
        if reached is not None:
            break
    model.get_env().close()
    return {
        "env": env_id,
        "method": method,
        "knowledge": [k.name for k in policy_knowledge(model.policy)],
        "seed": seed,
        "frames_to_threshold": reached,
        "confirm_return": confirmed if reached is not None else None,
        "frames_trained": int(model.num_timesteps),
        "max_frames": args.max_frames,
        "seconds": round(time.perf_counter() - start, 1),
        "curve": curve,
    }


def _median_frames(runs: list[dict[str, Any]], cap: int) -> int | str:
    """Median over all seeds, a seed that never reached the threshold counting as past the cap."""
    frames = sorted(float("inf") if r["frames_to_threshold"] is None else r["frames_to_threshold"] for r in runs)
    mid = median(frames)
    return f"> {cap}" if mid == float("inf") else int(mid)


def run(args: argparse.Namespace) -> dict[str, Any]:
    set_threads(args.threads)
    args.max_frames = cap_frames(args.max_frames)
    log = args.log or Path(args.results_dir) / f"sample-efficiency-{time.strftime('%Y%m%d-%H%M%S')}.jsonl"
    log.parent.mkdir(parents=True, exist_ok=True)
    print(f"progress log: {log}", flush=True)
    with log.open("a") as f:
        f.write(json.dumps({"machine": machine_info(), "args": {k: str(v) for k, v in vars(args).items()}}) + "\n")
    runs = [
        run_one(env_id, method, seed, args, log)
        for env_id in args.envs
        for seed in range(args.seed_offset, args.seed_offset + args.seeds)
        for method in args.methods
    ]
    rows = []
    for env_id in args.envs:
        for method in args.methods:
            mine = [r for r in runs if r["env"] == env_id and r["method"] == method]
            hits = [r["frames_to_threshold"] for r in mine if r["frames_to_threshold"] is not None]
            rows.append(
                [
                    env_id,
                    "PPO-KGRL" if method == "kgrl" else "PPO",
                    f"{len(hits)}/{len(mine)}",
                    _median_frames(mine, args.max_frames),
                    " ".join(str(r["frames_to_threshold"] or "-") for r in mine),
                ]
            )
    print_table(
        f"Frames until mean eval return >= {args.threshold} (eval every {args.eval_every}, "
        f"{args.eval_episodes} episodes, confirmed on {args.confirm_episodes}; cap {args.max_frames})",
        ["env", "method", "reached", "median frames", "per seed"],
        rows,
    )
    settings = {k: v for k, v in vars(args).items() if k not in ("func", "log", "action")}
    path = write_result("sample-efficiency", {"settings": settings, "log": str(log), "runs": runs}, args.results_dir)
    print(f"\nwrote {path}")
    return {"runs": runs}
