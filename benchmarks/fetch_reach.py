"""SAC-KGRL (``move_to_goal``) against plain SAC on FetchReach-v4 with the paper's Reach preset.

Both methods use the same preset (``src/kgrl/experiments/presets/sac.yml``: 64x2 nets, lr 1e-3,
batch 256, gamma 0.95, HER ``future``), the same seed and the same number of steps; each is then
evaluated greedily on 100 episodes with seeds disjoint from training. The paper's target
(Figure 6): SAC-KGRL succeeds >= 0.9 within 20k steps.

Usage::

    python benchmarks/fetch_reach.py --seeds 1 --steps 20000

Writes ``bench-results/fetch_reach.json`` and prints a table.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from kgrl.envs import make_env
from kgrl.evaluation import evaluate
from kgrl.experiments.config import resolve_config
from kgrl.experiments.runner import EVAL_SEED_OFFSET, build_model, env_spec

ENV_ID = "FetchReach-v4"
METHODS = ("kgrl", "rl")


def run_one(method: str, seed: int, steps: int, episodes: int) -> dict[str, Any]:
    """Train one method from the preset, evaluate it, and time the training.

    :param method: ``"kgrl"`` (with ``move_to_goal``) or ``"rl"`` (plain SAC).
    :param seed: training seed; evaluation uses ``seed + EVAL_SEED_OFFSET``.
    :param steps: environment steps to train.
    :param episodes: evaluation episodes.
    :return: a JSON-ready record.
    """
    cfg = resolve_config(env=ENV_ID, algo="sac", overrides={"method": method, "seed": seed, "timesteps": steps})
    env = make_env(env_spec(cfg), n_envs=cfg.n_envs, seed=seed)
    model = build_model(cfg, env)
    start = time.perf_counter()
    model.learn(steps)
    seconds = time.perf_counter() - start
    env.close()
    eval_env = make_env(env_spec(cfg), n_envs=10, seed=seed + EVAL_SEED_OFFSET)
    result = evaluate(model, eval_env, episodes, deterministic=True)
    weights: dict[str, float] = {}
    if method == "kgrl":
        # How much the trained agent still follows the rule at the start of fresh episodes.
        weights = {k: float(v.mean()) for k, v in model.policy.knowledge_weights(eval_env.reset()).items()}
    eval_env.close()
    record: dict[str, Any] = {
        "method": f"sac-{method}",
        "seed": seed,
        "steps": steps,
        "knowledge": list(cfg.knowledge),
        "success_rate": result.success_rate,
        "mean_return": result.mean_return,
        "train_seconds": seconds,
        "steps_per_second": steps / seconds,
        "initial_attention": weights,
    }
    return record


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=1, help="number of seeds (0, 1, ...)")
    parser.add_argument("--steps", type=int, default=20_000, help="training steps per run")
    parser.add_argument("--episodes", type=int, default=100, help="evaluation episodes")
    parser.add_argument(
        "--threads", type=int, default=1, help="torch CPU threads (1 is fastest on a shared 2-core box)"
    )
    parser.add_argument("--out", default="bench-results/fetch_reach.json", help="JSON output path")
    args = parser.parse_args(argv)
    th.set_num_threads(args.threads)

    records = []
    for seed in range(args.seeds):
        for method in METHODS:
            rec = run_one(method, seed, args.steps, args.episodes)
            line = f"seed {seed} {rec['method']}: success {rec['success_rate']:.2f}"
            print(f"{line}, {rec['steps_per_second']:.1f} steps/s", flush=True)
            records.append(rec)

    summary = {}
    for method in METHODS:
        rows = [r for r in records if r["method"] == f"sac-{method}"]
        summary[f"sac-{method}"] = {
            "success_rate_mean": float(np.mean([r["success_rate"] for r in rows])),
            "success_rate_min": float(np.min([r["success_rate"] for r in rows])),
            "steps_per_second_mean": float(np.mean([r["steps_per_second"] for r in rows])),
        }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(
        json.dumps(
            {
                "env": ENV_ID,
                "steps": args.steps,
                "seeds": args.seeds,
                "episodes": args.episodes,
                "torch_threads": args.threads,
                "paper_target": "SAC-KGRL success >= 0.9 within 20k steps",
                "summary": summary,
                "runs": records,
            },
            indent=2,
        )
    )
    print(f"\n{ENV_ID}, {args.steps} steps, {args.seeds} seed(s), {args.episodes} greedy eval episodes")
    print(f"{'method':<10} {'success (mean)':>15} {'success (min)':>14} {'steps/s':>9}")
    for name, s in summary.items():
        rates = f"{s['success_rate_mean']:>15.2f} {s['success_rate_min']:>14.2f}"
        print(f"{name:<10} {rates} {s['steps_per_second_mean']:>9.1f}")
    print(f"written {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
