"""The figure of the docs' "Writing knowledge" tutorial: a user's rule on CartPole-v1, from rule to trained agent.

``python -m benchmarks tutorial_cartpole run [--out DIR] [--dest DIR] [--timesteps N]`` runs, as a user runs
them (``--dest docs/results`` updates the docs' figure; the default writes under bench-results/):

- ``kgrl train --env CartPole-v1 --knowledge docs.snippets.cartpole_rule:push_towards_pole`` (PPO-KGRL);
- ``kgrl train --env CartPole-v1 --method rl`` (plain PPO, the same network and settings);
- ``kgrl explain`` of the PPO-KGRL run (the weights over one episode).

It writes ``DEST/tutorial_cartpole.png`` (the training return of both runs, and the PPO-KGRL run's mean
attention weights per rollout) and ``DEST/tutorial_cartpole.json`` (the commands, the machine, the date, the
final evaluations and the explained episode), and copies the explained episode's ``attention.png`` beside them.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pandas as pd

from benchmarks.harness import alias_main, command, write_json

RULE = "docs.snippets.cartpole_rule:push_towards_pole"
SOLVED = 475.0  # CartPole-v1's reward threshold in Gymnasium's registry


def frames_to(curve: pd.DataFrame, level: float) -> int | None:
    """The frames at the first row of ``progress.csv`` whose mean training return is ``level`` or more."""
    reached = curve[curve["rollout/ep_rew_mean"] >= level]
    return None if reached.empty else int(reached["time/total_timesteps"].iloc[0])


def _kgrl(*args: str) -> list[str]:
    return [sys.executable, "-m", "kgrl.cli", *args]


def _run(cmd: list[str]) -> str:
    print("$ kgrl " + " ".join(cmd[3:]), flush=True)
    done = subprocess.run(cmd, check=True, capture_output=True, text=True)
    print(done.stdout, end="", flush=True)
    return done.stdout


def plot(curves: dict[str, pd.DataFrame], weights: pd.DataFrame, path: Path) -> None:
    """Training return of each run (left) and the PPO-KGRL run's attention weights (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax in (left, right):
        ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x / 1000:.0f}k"))
    for label, df in curves.items():
        left.plot(df["time/total_timesteps"], df["rollout/ep_rew_mean"], label=label)
    left.set(xlabel="frames", ylabel="mean training return (last 100 episodes)", title="CartPole-v1")
    left.legend()
    for column in weights.columns:
        if column.startswith("rollout/weight/"):
            name = column.removeprefix("rollout/weight/").split(":")[-1]
            right.plot(weights["time/total_timesteps"], weights[column], label=name)
    right.set(xlabel="frames", ylabel="mean attention weight per rollout", ylim=(0, 1), title="PPO-KGRL")
    right.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--out",
        default="bench-results/tutorial_cartpole/runs",
        help="where the two run directories go (default %(default)s)",
    )
    p.add_argument(
        "--dest",
        default="bench-results/tutorial_cartpole",
        help="where the figure and its JSON go (default bench-results/tutorial_cartpole; docs/results for the docs)",
    )
    p.add_argument(
        "--timesteps",
        type=int,
        default=None,
        help="frames of each training (default: the CartPole preset's, as the tutorial; KGRL_MAX_FRAMES caps it)",
    )


def run(args: argparse.Namespace) -> int:
    from kgrl.machine import machine_info

    out, dest = Path(args.out), Path(args.dest)
    dest.mkdir(parents=True, exist_ok=True)
    runs = {"PPO-KGRL (push_towards_pole)": out / "kgrl", "PPO": out / "ppo"}
    commands = [
        ["train", "--env", "CartPole-v1", "--knowledge", RULE, "--out", str(runs["PPO-KGRL (push_towards_pole)"])],
        ["train", "--env", "CartPole-v1", "--method", "rl", "--out", str(runs["PPO"])],
        ["explain", str(runs["PPO-KGRL (push_towards_pole)"]), "--no-animation"],
    ]
    budget = [] if args.timesteps is None else ["--timesteps", str(args.timesteps)]
    commands[0] += budget
    commands[1] += budget
    for cmd in commands:
        _run(_kgrl(*cmd, *(["--overwrite", "--no-progress"] if cmd[0] == "train" else [])))
    curves = {label: pd.read_csv(run / "progress.csv") for label, run in runs.items()}
    plot(curves, curves["PPO-KGRL (push_towards_pole)"], dest / "tutorial_cartpole.png")
    shutil.copyfile(runs["PPO-KGRL (push_towards_pole)"] / "attention.png", dest / "tutorial_cartpole_attention.png")
    result: dict[str, Any] = {
        "command": command(),
        "runs_as": ["kgrl " + " ".join(c) for c in commands],
        "machine": machine_info(),
        "frames_to_solved": {},  # the first rollout whose mean training return (last 100 episodes) >= SOLVED
        "final_eval": {label: json.loads((run / "eval.json").read_text()) for label, run in runs.items()},
        "explained_episode": json.loads((runs["PPO-KGRL (push_towards_pole)"] / "attention.json").read_text()),
    }
    for label, run in runs.items():
        for bulky in ("returns", "successes"):
            result["final_eval"][label].pop(bulky, None)
        result["final_eval"][label]["train"] = json.loads((run / "train.json").read_text())
        result["frames_to_solved"][label] = frames_to(curves[label], SOLVED)
    episode = result.pop("explained_episode")
    result["explained_episode"] = {
        "steps": len(episode["actions"]),
        "return": episode["return"],
        "mean_weight": {name: sum(w) / len(w) for name, w in episode["weights"].items()},
    }
    write_json(dest / "tutorial_cartpole.json", result)
    print(
        f"wrote {dest / 'tutorial_cartpole.png'}, {dest / 'tutorial_cartpole_attention.png'}, "
        f"{dest / 'tutorial_cartpole.json'}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(alias_main("tutorial_cartpole"))
