"""Figure 7's protocol: the share of Reach's goals already reached when an episode starts, by goal range.

``python -m benchmarks fig7_protocol run [--resets 1000] [--out docs/results]`` resets FetchReach-v4 at each goal
range (``goal_scale``, 0.1 to 1 times the original) and counts the episodes whose goal lies within Reach's
success threshold of the gripper at reset, so that doing nothing succeeds. It writes
``OUT/fig7_protocol_reset.json`` and ``.md``. The training runs that go with it are the experiment
``benchmarks/experiments/fig7_protocol.yml`` (`kgrl reproduce`).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from benchmarks.harness import alias_main, command, write_json, write_text
from kgrl.envs import EnvSpec, make_single_env
from kgrl.machine import cpu_model

SCALES = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)


def reset_share(scale: float, resets: int, seed: int = 0) -> dict[str, float]:
    env = make_single_env(EnvSpec("FetchReach-v4", goal_scale=scale))
    threshold = float(env.unwrapped.distance_threshold)
    distances = []
    for i in range(resets):
        obs, _ = env.reset(seed=seed + i)
        distances.append(float(np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"])))
    env.close()
    d = np.asarray(distances)
    return {
        "goal_scale": scale,
        "threshold": threshold,
        "reached_at_reset": float(np.mean(d < threshold)),
        "mean_distance": float(d.mean()),
        "max_distance": float(d.max()),
    }


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--resets", type=int, default=1000, help="episodes reset at each goal range")
    add_report_arguments(p)


def add_report_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="bench-results", help="where the JSON and Markdown go")


def run(args: argparse.Namespace) -> int:
    rows = [reset_share(s, args.resets) for s in SCALES]
    meta = {"command": command(), "machine": cpu_model(), "date": time.strftime("%Y-%m-%d")}
    write_json(Path(args.out) / "fig7_protocol_reset.json", {"meta": meta, "rows": rows})
    return report(args)


def report(args: argparse.Namespace) -> int:
    """``OUT/fig7_protocol_reset.md`` from the JSON ``run`` wrote there."""
    out = Path(args.out)
    source = out / "fig7_protocol_reset.json"
    if not source.is_file():
        raise SystemExit(f"{source} does not exist; `python -m benchmarks fig7_protocol run` writes it")
    data = json.loads(source.read_text())
    meta, rows = data["meta"], data["rows"]
    lines = [
        "# Reach: goals already reached at reset, by goal range",
        "",
        f"`{meta['command']}`, {meta['machine']}, {meta['date']}. Gymnasium-Robotics' FetchReach-v4: the goal is the",
        "gripper's start plus a uniform offset within the goal range on each axis; success is a distance",
        f"below {rows[0]['threshold']:g} m.",
        "",
        "| goal range | reached at reset | mean distance (m) | largest distance (m) |",
        "|---|---|---|---|",
    ]
    lines += [
        f"| {r['goal_scale']:g}x | {r['reached_at_reset']:.2f} | {r['mean_distance']:.3f} | {r['max_distance']:.3f} |"
        for r in rows
    ]
    write_text(out / "fig7_protocol_reset.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(alias_main("fig7_protocol"))
