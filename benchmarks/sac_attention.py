"""Does SAC-KGRL keep the knowledge that works? The attention on a solving rule through training.

``python -m benchmarks sac_attention run [--variants ...] [--seeds 3] [--steps 10000]`` trains SAC-KGRL on
MountainCarContinuous-v0 with one user-written Gaussian rule, ``push_with_velocity`` (mean +0.9 when the
velocity is >= 0, else -0.9; log-std -1: it alone scores about 91, the task counts as solved at 90),
next to plain SAC, and every ``--every`` steps records, over a fixed batch of states (the first 256
random-action states of the replay buffer):

- ``weight``: the mean attention weight on the rule (the weight the agent acts by: 1 while a closed
  handover keeps the inner policy from acting);
- ``alpha``: SAC's entropy coefficient;
- ``entropy``: the mixture's entropy, estimated as ``-mean log pi(a)`` of sampled actions;
- ``alpha_log_pi`` and ``minus_q``: the two parts of SAC's actor loss, ``alpha * log pi(a)`` and
  ``-min_k Q_k(s, a)``, averaged over the batch;
- ``return``: the greedy mean return over ``--episodes`` evaluation episodes (their own seeds).

Variants (``--variants``):
- ``paper``: SAC-KGRL as the paper trains it: the entropy term of the actor's loss differentiated through
  the whole mixture, attention included (``attention_entropy: true``, ``--attention-entropy``);
- ``q_only``: the entropy term reaches the inner policy's Gaussian only; the attention learns from Q
  alone (``attention_entropy: false``, the SAC preset's default off Fetch);
- ``alpha0.1``: the paper's method with SAC's entropy coefficient starting at 0.1 (``ent_coef: auto_0.1``);
- ``q_only+alpha0.1``: both;
- ``handover``: ``q_only`` with ``inner_sac`` and the handover (``handover: 0.2``): the rule acts until the
  inner policy, measured alone in greedy episodes, scores as well (the Fetch presets' setting);
- ``sac``: plain SAC, no knowledge.

Hyperparameters: gamma 0.99, tau 0.01, lr 7.3e-4, batch 256, 1000 random steps
first, nets 256x2, the key/query MLPs of the SAC preset (32). Each (variant, seed) is a cell,
``OUT/cells/<variant>_s<seed>.json``, skipped once written; ``report`` (run ends with it) writes
``OUT/sac_attention.json`` and ``OUT/sac_attention.png`` from them.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

import kgrl
from benchmarks.harness import Cell, alias_main, command, read_cells, run_cells, write_json
from kgrl.budget import cap_frames
from kgrl.envs import make_env
from kgrl.evaluation import evaluate
from kgrl.experiments.build import EVAL_SEED_OFFSET, build_model, env_spec, set_threads
from kgrl.experiments.config import resolve_config
from kgrl.machine import cpu_model
from kgrl.policies import AttentionPolicy

ENV_ID = "MountainCarContinuous-v0"
OUT = "bench-results/sac_attention"
RULE = "push_with_velocity"


@kgrl.knowledge(RULE, kind="gaussian", action_dim=1)
def push_with_velocity(obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """Push in the direction the car moves (+0.9 when its velocity is >= 0, else -0.9); log-std -1."""
    mean = th.where(obs[:, 1:2] >= 0, 0.9, -0.9).to(obs.dtype)
    return mean, th.full_like(mean, -1.0)


VARIANTS: dict[str, dict[str, Any]] = {
    "paper": {"method": "kgrl", "attention_entropy": True},
    "q_only": {"method": "kgrl", "attention_entropy": False},
    "alpha0.1": {"method": "kgrl", "attention_entropy": True, "algo_kwargs": {"ent_coef": "auto_0.1"}},
    "q_only+alpha0.1": {"method": "kgrl", "attention_entropy": False, "algo_kwargs": {"ent_coef": "auto_0.1"}},
    "handover": {"method": "kgrl", "attention_entropy": False, "inner_sac": True, "handover": 0.2},
    "sac": {"method": "rl"},
}
HYPERPARAMETERS = {
    "gamma": 0.99,
    "tau": 0.01,
    "learning_rate": 7.3e-4,
    "batch_size": 256,
    "learning_starts": 1000,
    "buffer_size": 100_000,
}


# The SAC preset these variants were measured against: SAC's temperature on the mixture's entropy, and the
# inner policy trained apart only where a variant says so. The preset's defaults differ on both
# (benchmarks.sac_entropy measures them).
MEASURED_AGAINST = {"entropy_of": "mixture", "inner_sac": False}


def config_for(variant: str, seed: int, steps: int, env: str = ENV_ID):
    over = dict(VARIANTS[variant])
    over = {
        **MEASURED_AGAINST,
        **over,
        "seed": seed,
        "timesteps": steps,
        "knowledge": [RULE] if over["method"] == "kgrl" else [],
        "algo_kwargs": {**HYPERPARAMETERS, **over.get("algo_kwargs", {})},
        "policy_kwargs": {"net_arch": [256, 256]},
        "threads": 1,
    }
    return resolve_config(env=env, algo="sac", overrides=over)


class Probe(BaseCallback):
    """Every ``every`` steps: attention, alpha, entropy, the actor loss's parts, the greedy return."""

    def __init__(self, eval_env: Any, eval_seed: int, every: int, episodes: int):
        super().__init__()
        self.eval_env, self.eval_seed, self.every, self.episodes = eval_env, eval_seed, every, episodes
        self.points: list[dict[str, Any]] = []
        self.states: th.Tensor | None = None

    def _on_step(self) -> bool:
        if self.num_timesteps % self.every == 0:
            self.points.append(self.measure())
        return True

    def measure(self) -> dict[str, Any]:
        model = self.model
        point: dict[str, Any] = {"steps": self.num_timesteps}
        buffer = model.replay_buffer
        if self.states is None and (buffer.full or buffer.pos >= 256):
            self.states = th.as_tensor(buffer.observations[:256, 0], device=model.device)
        if self.states is not None:
            obs = self.states
            with th.no_grad():
                actions, log_prob = model.actor.action_log_prob(obs)
                q = th.cat(model.critic(obs, actions), dim=1).min(dim=1).values
                alpha = (
                    float(th.exp(model.log_ent_coef))
                    if model.log_ent_coef is not None
                    else float(model.ent_coef_tensor)
                )
                point.update(
                    alpha=alpha,
                    entropy=float(-log_prob.mean()),
                    alpha_log_pi=float(alpha * log_prob.mean()),
                    minus_q=float(-q.mean()),
                )
                if isinstance(model.policy, AttentionPolicy):
                    weights = model.policy.knowledge_weights(obs)
                    point["weight"] = float(weights[RULE].mean()) if RULE in weights else None
        if hasattr(model, "handover_open"):
            point["handover_open"] = bool(model.handover_open)
        self.eval_env.seed(self.eval_seed)
        point["return"] = evaluate(model, self.eval_env, self.episodes, deterministic=True).mean_return
        return point


def run_one(variant: str, seed: int, steps: int, every: int, episodes: int, env: str = ENV_ID) -> dict[str, Any]:
    cfg = config_for(variant, seed, steps, env)
    set_threads(cfg.compute.threads)  # one torch thread, as `kgrl train` runs (two spin against each other on 2 cores)
    train_env = make_env(env_spec(cfg), n_envs=1, seed=seed)
    model = build_model(cfg, train_env)
    eval_seed = seed + EVAL_SEED_OFFSET
    eval_env = make_env(env_spec(cfg), n_envs=min(episodes, 5), seed=eval_seed)
    probe = Probe(eval_env, eval_seed, every, episodes)
    start = time.perf_counter()
    model.learn(steps, callback=probe)
    seconds = time.perf_counter() - start
    eval_env.close()
    train_env.close()
    return {"variant": variant, "seed": seed, "steps": steps, "seconds": seconds, "curve": probe.points}


def plot(records: list[dict[str, Any]], path: Path) -> Path:
    from kgrl.plots import plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    colours = {v: f"C{i}" for i, v in enumerate(VARIANTS)}
    for r in records:
        steps = [p["steps"] for p in r["curve"]]
        c = colours[r["variant"]]
        label = r["variant"] if r["seed"] == 0 else None
        axes[0].plot(steps, [p["return"] for p in r["curve"]], color=c, label=label, alpha=0.8)
        if any(p.get("weight") is not None for p in r["curve"]):
            axes[1].plot(steps, [p.get("weight", np.nan) for p in r["curve"]], color=c, label=label, alpha=0.8)
        axes[2].plot(steps, [p.get("alpha", np.nan) for p in r["curve"]], color=c, label=label, alpha=0.8)
    axes[0].axhline(90, color="grey", lw=0.6)
    for ax, title in zip(
        axes, ("greedy mean return", f"mean attention weight on {RULE}", "alpha (entropy coefficient)")
    ):
        ax.set_title(title)
        ax.set_xlabel("steps")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[2].set_yscale("log")
    fig.suptitle(f"{ENV_ID}: SAC-KGRL with {RULE}, one line per seed")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def summary(records: list[dict[str, Any]], target: float = 90.0) -> list[dict[str, Any]]:
    rows = []
    for variant in dict.fromkeys(r["variant"] for r in records):
        rs = [r for r in records if r["variant"] == variant]
        first = [next((p["steps"] for p in r["curve"] if p["return"] >= target), None) for r in rs]
        rows.append(
            {
                "variant": variant,
                "seeds": [r["seed"] for r in rs],
                "first_at_target": first,
                "final_return": [r["curve"][-1]["return"] for r in rs],
                "min_weight_after_start": [
                    min((p["weight"] for p in r["curve"][1:] if p.get("weight") is not None), default=None) for r in rs
                ],
                "steps_per_second": [r["steps"] / r["seconds"] for r in rs],
            }
        )
    return rows


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS))
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--steps", type=int, default=10_000, help="training steps per run (KGRL_MAX_FRAMES caps it)")
    p.add_argument("--every", type=int, default=500)
    p.add_argument("--episodes", type=int, default=5)
    p.add_argument("--out", default=OUT, help="where the cells and the report go (default %(default)s)")


def add_report_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS), help="in the report")
    p.add_argument("--out", default=OUT, help="the cells' folder, where the report goes (default %(default)s)")


def _made(variant: str, seed: int, args: argparse.Namespace) -> dict[str, Any]:
    record = run_one(variant, seed, args.steps, args.every, args.episodes)
    last = record["curve"][-1]
    print(
        f"{variant} seed {seed}: return {last['return']:.1f}, weight {last.get('weight')}, {record['seconds']:.0f} s",
        flush=True,
    )
    return record


def run(args: argparse.Namespace) -> int:
    args.steps = cap_frames(args.steps)
    out = Path(args.out)
    run_cells(
        Cell(f"{variant} seed {seed}", out / "cells" / f"{variant}_s{seed}.json", partial(_made, variant, seed, args))
        for variant in args.variants
        for seed in range(args.seeds)
        if (variant, seed) not in {(r["variant"], r["seed"]) for r in _legacy(out)}
    )
    return report(args)


def _legacy(out: Path) -> list[dict[str, Any]]:
    """The runs an output folder holds from before the cells: one JSON line each in ``runs.jsonl``."""
    log = out / "runs.jsonl"
    return [json.loads(line) for line in log.read_text().splitlines()] if log.is_file() else []


def report(args: argparse.Namespace) -> int:
    """``OUT/sac_attention.json`` and ``.png`` from the finished cells of the variants asked for."""
    out = Path(args.out)
    records = [r for r in [*_legacy(out), *read_cells(out / "cells")] if r["variant"] in args.variants]
    if not records:
        raise SystemExit(f"no finished runs under {out}; `python -m benchmarks sac_attention run --out {out}` first")
    rows = summary(records)
    meta = {
        "command": command(),
        "machine": cpu_model(),
        "date": time.strftime("%Y-%m-%d"),
        "hyperparameters": HYPERPARAMETERS,
    }
    write_json(out / "sac_attention.json", {"meta": meta, "summary": rows, "runs": records})
    plot(records, out / "sac_attention.png")
    for row in rows:
        print(json.dumps(row))
    return 0


if __name__ == "__main__":
    sys.exit(alias_main("sac_attention"))
