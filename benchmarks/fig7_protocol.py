"""Figure 7's protocol: the share of Reach's goals already reached when an episode starts, by goal range.

``python -m benchmarks.fig7_protocol [--resets 1000] [--out docs/results]`` resets FetchReach-v4 at each goal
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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.fig7_protocol", description=__doc__)
    p.add_argument("--resets", type=int, default=1000, help="episodes reset at each goal range")
    p.add_argument("--out", default="bench-results", help="where the JSON and Markdown go")
    args = p.parse_args(argv)
    rows = [reset_share(s, args.resets) for s in SCALES]
    meta = {
        "command": f"python -m benchmarks.fig7_protocol --resets {args.resets}",
        "machine": cpu_model(),
        "date": time.strftime("%Y-%m-%d"),
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "fig7_protocol_reset.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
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
    (out / "fig7_protocol_reset.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
