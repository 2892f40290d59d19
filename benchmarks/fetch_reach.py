"""SAC-KGRL (``move_to_goal``) against plain SAC on FetchReach-v4 with the paper's Reach preset.

Methods (``--methods``): ``kgrl`` is SAC-KGRL as the preset trains it (``inner_sac`` on: the inner
policy is also trained as a SAC actor of its own), ``kgrl-paper`` the same with ``inner_sac`` off (the
paper's method), ``rl`` plain SAC. All use the same preset (``src/kgrl/experiments/presets/sac.yml``:
64x2 nets, lr 1e-3, batch 256, gamma 0.95, HER ``future``), the same seed and the same number of
steps; each is then evaluated greedily on 100 episodes with seeds disjoint from training. The paper's target
(Figure 6): SAC-KGRL succeeds >= 0.9 within 20k steps.

Every ``--curve-every`` steps a learning curve point is taken on ``--curve-episodes`` greedy episodes
(their own seeds): the success rate of the agent, for SAC-KGRL also that of its inner policy alone
(a copy of the policy with the knowledge removed) and the inner policy's mean attention weight over
those episodes. ``--config`` takes a run config file (as ``kgrl train --config``), for ablations.

Usage::

    python -m benchmarks fetch_reach run --seeds 3 --steps 20000

Writes ``bench-results/fetch_reach.json`` and a plot beside it (``.png``), and prints a table.
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, CallbackList

from benchmarks.harness import alias_main, command, fail, write_json
from kgrl.budget import cap_frames
from kgrl.envs import make_env
from kgrl.evaluation import evaluate
from kgrl.experiments.build import EVAL_SEED_OFFSET, build_model, env_spec, uses_inner_sac
from kgrl.experiments.config import resolve_config
from kgrl.policies import KnowledgeSetMixin

ENV_ID = "FetchReach-v4"
# kgrl: the preset (inner_sac on); kgrl-paper: the same without inner_sac (the paper's method); rl: plain SAC
METHODS = ("kgrl", "kgrl-paper", "rl")
CURVE_SEED_OFFSET = 20_000  # learning-curve episodes: seeds apart from training and final evaluation


class LearningCurve(BaseCallback):
    """Greedy success every ``every`` steps: the agent, and (SAC-KGRL) its inner policy alone."""

    def __init__(self, env: Any, env_seed: int, every: int, episodes: int):
        super().__init__()
        self.env, self.env_seed, self.every, self.episodes = env, env_seed, every, episodes
        self.points: list[dict[str, Any]] = []
        self.seconds = 0.0  # spent evaluating, to leave out of the training speed

    def _on_step(self) -> bool:
        if self.num_timesteps % self.every == 0:
            start = time.perf_counter()
            self.points.append(self.measure())
            self.seconds += time.perf_counter() - start
        return True

    def measure(self) -> dict[str, Any]:
        policy = self.model.policy
        point: dict[str, Any] = {"steps": self.num_timesteps}
        self.env.seed(self.env_seed)
        point["success"] = evaluate(policy, self.env, self.episodes, deterministic=True).success_rate
        if isinstance(policy, KnowledgeSetMixin):
            self.env.seed(self.env_seed)
            weights = policy.knowledge_weights(self.env.reset())
            point["inner_weight"] = float(weights["inner"].mean())
            inner_only = copy.deepcopy(policy)
            inner_only.set_knowledge([])
            self.env.seed(self.env_seed)
            point["inner_success"] = evaluate(inner_only, self.env, self.episodes, deterministic=True).success_rate
        return point


def run_one(
    method: str, seed: int, steps: int, episodes: int, curve_every: int, curve_episodes: int, config: str | None
) -> dict[str, Any]:
    """Train one method from the preset, evaluate it, and time the training.

    :param method: ``"kgrl"`` (SAC-KGRL with ``move_to_goal``, as the preset: ``inner_sac`` on),
        ``"kgrl-paper"`` (the same with ``inner_sac`` off) or ``"rl"`` (plain SAC).
    :param seed: training seed; evaluation uses ``seed + EVAL_SEED_OFFSET``.
    :param steps: environment steps to train.
    :param episodes: evaluation episodes.
    :param curve_every: steps between learning-curve points (0: none).
    :param curve_episodes: episodes per learning-curve point.
    :param config: optional run config file merged over the preset.
    :return: a JSON-ready record.
    """
    overrides: dict[str, Any] = {"method": "rl" if method == "rl" else "kgrl", "seed": seed, "timesteps": steps}
    if method == "kgrl-paper":
        overrides["inner_sac"] = False
    cfg = resolve_config(env=ENV_ID, algo="sac", config_file=config, overrides=overrides)
    env = make_env(env_spec(cfg), n_envs=cfg.envs.n_envs, seed=seed)
    model = build_model(cfg, env)  # InnerPolicySAC with inner_sac, as `kgrl train` builds it
    callbacks: list[BaseCallback] = []
    curve = None
    if curve_every > 0:
        curve_seed = seed + CURVE_SEED_OFFSET
        curve_env = make_env(env_spec(cfg), n_envs=min(curve_episodes, 10), seed=curve_seed)
        curve = LearningCurve(curve_env, curve_seed, curve_every, curve_episodes)
        callbacks.append(curve)
    start = time.perf_counter()
    model.learn(steps, callback=CallbackList(callbacks))
    seconds = time.perf_counter() - start - (curve.seconds if curve else 0.0)  # training alone
    env.close()
    eval_env = make_env(env_spec(cfg), n_envs=10, seed=seed + EVAL_SEED_OFFSET)
    result = evaluate(model, eval_env, episodes, deterministic=True)
    weights: dict[str, float] = {}
    if method != "rl":
        # How much the trained agent still follows the rule at the start of fresh episodes.
        weights = {k: float(v.mean()) for k, v in model.policy.knowledge_weights(eval_env.reset()).items()}
    eval_env.close()
    variant = "sac-rl" if method == "rl" else "sac-kgrl" if uses_inner_sac(cfg) else "sac-kgrl-paper"
    return {
        "method": variant,
        "seed": seed,
        "steps": steps,
        "knowledge": list(cfg.knowledge),
        "inner_sac": uses_inner_sac(cfg),
        "policy_kwargs": {k: str(v) for k, v in cfg.head.policy_kwargs.items()},
        "success_rate": result.success_rate,
        "mean_return": result.mean_return,
        "train_seconds": seconds,
        "steps_per_second": steps / seconds,
        "initial_attention": weights,
        "curve": curve.points if curve else [],
    }


VARIANTS = {  # label and colour of each variant in the plot
    "sac-rl": ("SAC", "tab:gray"),
    "sac-kgrl": ("SAC-KGRL (inner_sac)", "tab:blue"),
    "sac-kgrl-paper": ("SAC-KGRL (paper: no inner_sac)", "tab:green"),
}


def plot_curves(records: list[dict[str, Any]], out: Path) -> Path | None:
    """Success against steps: one thin line per seed, the mean over seeds in bold; for SAC-KGRL also
    its inner policy alone (dotted) and the attention to it (dashed)."""
    if not any(r["curve"] for r in records):
        return None
    from kgrl.plots import plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for variant, (label, color) in VARIANTS.items():
        for key, suffix, style in (
            ("success", "", "-"),
            ("inner_success", ", inner policy alone", ":"),
            ("inner_weight", ", attention to inner", "--"),
        ):
            rows = [r["curve"] for r in records if r["method"] == variant and r["curve"] and key in r["curve"][0]]
            if not rows:
                continue
            steps = [p["steps"] for p in rows[0]]
            values = np.array([[p[key] for p in c[: len(steps)]] for c in rows])
            for v in values:
                ax.plot(steps, v, color=color, linestyle=style, alpha=0.2, linewidth=1)
            name = label + suffix + (f" ({len(rows)} seeds)" if key == "success" else "")
            ax.plot(steps, values.mean(axis=0), color=color, linestyle=style, linewidth=2, label=name)
    ax.axhline(0.9, color="black", linewidth=0.8, alpha=0.5)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("greedy success rate / attention weight")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"{ENV_ID}: mean over seeds (thin lines: each seed)")
    ax.grid(alpha=0.3)
    ax.legend(loc="center right", fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def steps_to_target(curve: list[dict[str, Any]], target: float = 0.9) -> tuple[int | None, int | None]:
    """``(first curve point at >= target, first point from which every later one is >= target)``."""
    hits = [p["steps"] for p in curve if p["success"] >= target]
    stable = None
    for i, p in enumerate(curve):
        if all(q["success"] >= target for q in curve[i:]):
            stable = p["steps"]
            break
    return (hits[0] if hits else None), stable


def write_report(records: list[dict[str, Any]], meta: dict[str, Any], out: Path) -> None:
    """Summarise by variant, write the JSON and the plot, print a table."""
    summary = {}
    for variant in dict.fromkeys(r["method"] for r in records):
        rows = [r for r in records if r["method"] == variant]
        targets = [steps_to_target(r["curve"]) for r in rows]
        summary[variant] = {
            "seeds": [r["seed"] for r in rows],
            "success_rate": [r["success_rate"] for r in rows],
            "curve_first_at_0.9": [t[0] for t in targets],
            "curve_stays_at_0.9_from": [t[1] for t in targets],
            "success_rate_mean": float(np.mean([r["success_rate"] for r in rows])),
            "success_rate_min": float(np.min([r["success_rate"] for r in rows])),
            "steps_per_second_mean": float(np.mean([r["steps_per_second"] for r in rows])),
        }
    payload = {"env": ENV_ID, **meta, "paper_target": "SAC-KGRL success >= 0.9 within 20k steps"}
    write_json(out, {**payload, "summary": summary, "runs": records, "command": command()})
    steps = sorted({r["steps"] for r in records})
    print(f"\n{ENV_ID}, {'/'.join(map(str, steps))} steps, {meta.get('episodes', '?')} greedy eval episodes per run")
    print(f"{'variant':<16} {'seeds':>5} {'success (mean)':>15} {'success (min)':>14} {'steps/s':>9}")
    for name, row in summary.items():
        rates = f"{row['success_rate_mean']:>15.2f} {row['success_rate_min']:>14.2f}"
        print(f"{name:<16} {len(row['seeds']):>5} {rates} {row['steps_per_second_mean']:>9.1f}")
    if any(r["curve"] for r in records):
        print("\nlearning curve (greedy success on the curve episodes), steps per seed:")
        for name, row in summary.items():
            print(
                f"  {name:<16} first >= 0.9: {row['curve_first_at_0.9']}; >= 0.9 from then on: "
                f"{row['curve_stays_at_0.9_from']}"
            )
    print(f"written {out}")
    plot = plot_curves(records, out.with_suffix(".png"))
    if plot:
        print(f"written {plot}")


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seeds", type=int, default=1, help="number of seeds (0, 1, ...)")
    parser.add_argument("--first-seed", type=int, default=0, help="first seed")
    parser.add_argument("--steps", type=int, default=20_000, help="training steps per run (KGRL_MAX_FRAMES caps it)")
    parser.add_argument("--episodes", type=int, default=100, help="final evaluation episodes")
    parser.add_argument(
        "--methods",
        default="kgrl,rl",
        help="comma-separated: kgrl (SAC-KGRL as the preset, inner_sac on), kgrl-paper (inner_sac off), rl (plain SAC)",
    )
    parser.add_argument("--curve-every", type=int, default=2000, help="steps between learning-curve points (0: off)")
    parser.add_argument("--curve-episodes", type=int, default=20, help="greedy episodes per learning-curve point")
    parser.add_argument("--config", default=None, help="run config file merged over the preset (ablations)")
    parser.add_argument(
        "--threads", type=int, default=1, help="torch CPU threads (1 is fastest on a shared 2-core box)"
    )
    parser.add_argument("--out", default="bench-results/fetch_reach.json", help="JSON output path")
    parser.add_argument(
        "--merge",
        nargs="+",
        default=None,
        metavar="JSON",
        help="train nothing: combine the runs of earlier result files into --out (table and plot), as report does",
    )


def run(args: argparse.Namespace) -> int:
    args.steps = cap_frames(args.steps)
    if args.merge:
        return merge(args.merge, Path(args.out))
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = sorted(set(methods) - set(METHODS))
    if unknown:
        fail(f"unknown method(s) {', '.join(unknown)}; choose from {', '.join(METHODS)}")
    th.set_num_threads(args.threads)

    records = []
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        for method in methods:
            rec = run_one(method, seed, args.steps, args.episodes, args.curve_every, args.curve_episodes, args.config)
            line = f"seed {seed} {rec['method']}: success {rec['success_rate']:.2f}"
            curve = " ".join(f"{p['steps'] / 1000:g}k:{p['success']:.2f}" for p in rec["curve"])
            print(f"{line}, {rec['steps_per_second']:.1f} steps/s" + (f"; curve {curve}" if curve else ""), flush=True)
            records.append(rec)

    meta = {
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "episodes": args.episodes,
        "config": args.config,
        "torch_threads": args.threads,
    }
    write_report(records, meta, Path(args.out))
    return 0


def merge(paths: list[str], out: Path) -> int:
    """Train nothing: the table and plot of the runs in earlier result files, written to ``out``."""
    files = [json.loads(Path(f).read_text()) for f in paths]
    records = [r for f in files for r in f["runs"]]
    runs = [(r["method"], r["seed"], r["steps"]) for r in records]
    if len(set(runs)) < len(runs):
        fail("the files hold the same run (variant, seed, steps) more than once")
    meta = {"date": " / ".join(dict.fromkeys(f["date"] for f in files)), "episodes": files[0]["episodes"]}
    write_report(records, {**meta, "merged_from": paths}, out)
    return 0


def add_report_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("results", nargs="+", metavar="JSON", help="result files of run (their runs are combined)")
    p.add_argument("--out", default="bench-results/fetch_reach.json", help="JSON output path (default %(default)s)")


def report(args: argparse.Namespace) -> int:
    return merge(args.results, Path(args.out))


if __name__ == "__main__":
    raise SystemExit(alias_main("fetch_reach"))
