"""SAC-KGRL's entropy temperature while the agent follows a knowledge: ``entropy_of`` mixture against inner.

``python -m benchmarks.sac_entropy run --task mountaincar --variant inner --seed 0 [--steps 50000]`` trains one
cell and writes ``OUT/cells/<task>-<variant>-<seed>.json``; a finished cell is skipped, so the same command
list can be run again after an interruption. ``python -m benchmarks.sac_entropy report`` reads every cell of
``OUT`` and writes ``OUT/sac_entropy.json``, ``OUT/sac_entropy.md`` (the targets, checked) and
``OUT/sac_entropy.png``.

Tasks, each with a knowledge that solves it alone:

- ``mountaincar``: MountainCarContinuous-v0 with ``push_with_velocity`` (``benchmarks.sac_attention``),
  the hyperparameters of that benchmark;
- ``pendulum``: Pendulum-v1 with ``pendulum_swing_up`` (:mod:`kgrl.knowledge.classic`: energy shaping, then
  PD near the top), SAC
  as rl-zoo3 runs Pendulum (lr 1e-3, gamma 0.99; the SAC preset otherwise);
- ``lunarlander``: LunarLanderContinuous-v3 with ``lunar_lander_land`` (:mod:`kgrl.knowledge.classic`: PD on
  a lean and a glide path), SAC as rl-zoo3 runs LunarLanderContinuous (lr 7.3e-4, tau 0.01, gamma 0.99;
  the SAC preset's 1,000 warm-up steps and 256x256 networks), a task the issue's own report used;
- ``fetchreach``: FetchReach-v4 with the preset (``move_to_goal``, HER, inner_sac and the handover).

Variants, each on top of the task's preset (on the three classic-control tasks, without inner_sac and the
handover unless the variant names them):

- ``mixture``: ``entropy_of: mixture``, the temperature tuned on the mixture's entropy;
- ``inner``: ``entropy_of: inner``, tuned on the inner policy's entropy (:class:`kgrl.policies.sac.KGRLActor`);
- ``inner_unweighted``: a candidate measured and not kept: SAC's losses read the inner policy's log-density
  alone, at full weight wherever the knowledge acts (``entropy_of: inner`` at commit 6f8e145);
- ``paper``: the paper's method: mixture entropy differentiated through the attention, no inner_sac;
- ``handover``: ``inner``, with the inner policy trained apart (inner_sac) and the handover;
- ``handover_shared``: ``handover``, with SAC's temperature the inner step's (``shared_temperature``): the SAC
  preset's default;
- ``sac``: plain SAC, no knowledge.

Every step records SAC's temperature (alpha), so each point of a cell's curve holds alpha then and its
extremes since the last point. Every ``--every`` steps, over a fixed batch of states (the first 256 of the
replay buffer): the mixture's entropy ``-E log pi(a)`` and the inner policy's, the mean attention weight of
each component, and the greedy mean return (and success) over ``--episodes`` episodes on their own seeds;
with the handover, whether it is open and the mean return of its last measured episodes of each kind.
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

from benchmarks.harness import Cell, alias_main, run_cells, write_json, write_text
from benchmarks.sac_attention import HYPERPARAMETERS as MOUNTAINCAR_HYPERPARAMETERS
from benchmarks.sac_attention import RULE as MOUNTAINCAR_RULE
from kgrl.budget import cap_frames
from kgrl.envs import make_env
from kgrl.evaluation import evaluate
from kgrl.experiments.build import EVAL_SEED_OFFSET, build_model, env_spec, set_threads
from kgrl.experiments.config import RunConfig, resolve_config
from kgrl.machine import cpu_model
from kgrl.policies import AttentionPolicy

PENDULUM_RULE = "pendulum_swing_up"  # kgrl.knowledge.classic
LANDER_RULE = "lunar_lander_land"  # kgrl.knowledge.classic


# On the classic-control tasks a variant starts from the SAC preset without inner_sac and the handover, and
# names them where it uses them: the preset's own default is the ``handover_shared`` variant.
WITHOUT_INNER_SAC = {"inner_sac": False}
TASKS: dict[str, dict[str, Any]] = {
    "mountaincar": {
        "env": "MountainCarContinuous-v0",
        "knowledge": [MOUNTAINCAR_RULE],
        "overrides": {
            "algo_kwargs": dict(MOUNTAINCAR_HYPERPARAMETERS),
            "policy_kwargs": {"net_arch": [256, 256]},
            **WITHOUT_INNER_SAC,
        },
        "steps": 50_000,
        "every": 2_000,
    },
    "pendulum": {
        "env": "Pendulum-v1",
        "knowledge": [PENDULUM_RULE],
        "overrides": {"algo_kwargs": {"learning_rate": 1e-3, "gamma": 0.99}, **WITHOUT_INNER_SAC},
        "steps": 50_000,
        "every": 2_000,
    },
    "lunarlander": {
        "env": "LunarLanderContinuous-v3",
        "knowledge": [LANDER_RULE],
        "overrides": {
            "algo_kwargs": {"learning_rate": 7.3e-4, "tau": 0.01, "gamma": 0.99},
            "policy_kwargs": {"net_arch": [256, 256]},
            **WITHOUT_INNER_SAC,
        },
        "steps": 30_000,
        "every": 2_000,
    },
    "fetchreach": {
        "env": "FetchReach-v4",
        "knowledge": ["move_to_goal"],
        "overrides": {},
        "steps": 20_000,
        "every": 2_000,
    },
}
VARIANTS: dict[str, dict[str, Any]] = {
    "mixture": {"method": "kgrl", "entropy_of": "mixture"},
    "inner": {"method": "kgrl", "entropy_of": "inner"},
    "inner_unweighted": {"method": "kgrl", "entropy_of": "inner"},
    "paper": {"method": "kgrl", "entropy_of": "mixture", "attention_entropy": True, "inner_sac": False},
    "handover": {
        "method": "kgrl",
        "entropy_of": "inner",
        "inner_sac": True,
        "handover": 0.2,
        "shared_temperature": False,
    },
    "handover_shared": {
        "method": "kgrl",
        "entropy_of": "inner",
        "inner_sac": True,
        "handover": 0.2,
        "shared_temperature": True,
    },
    "sac": {"method": "rl"},
}
ALPHA_BOUNDS = (1e-3, 10.0)


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def config_for(task: str, variant: str, seed: int, steps: int) -> RunConfig:
    t = TASKS[task]
    over = _merge(t["overrides"], VARIANTS[variant])
    over.update(seed=seed, timesteps=steps, threads=1, knowledge=list(t["knowledge"]))
    return resolve_config(env=t["env"], algo="sac", overrides=over)


def alpha_of(model: Any) -> float:
    return (
        float(th.exp(model.log_ent_coef.detach())) if model.log_ent_coef is not None else float(model.ent_coef_tensor)
    )


class Probe(BaseCallback):
    """Alpha at every step; every ``every`` steps a point (see the module docstring)."""

    def __init__(self, eval_env: Any, eval_seed: int, every: int, episodes: int, knowledge: list[str]):
        super().__init__()
        self.eval_env, self.eval_seed, self.every, self.episodes = eval_env, eval_seed, every, episodes
        self.knowledge = knowledge
        self.points: list[dict[str, Any]] = []
        self.states: Any = None
        self._low, self._high = np.inf, -np.inf

    def _on_step(self) -> bool:
        if self.num_timesteps > self.model.learning_starts:
            a = alpha_of(self.model)
            self._low, self._high = min(self._low, a), max(self._high, a)
        if self.num_timesteps % self.every == 0:
            self.points.append(self.measure())
            self._low, self._high = np.inf, -np.inf
        return True

    def _fixed_states(self) -> Any:
        buffer = self.model.replay_buffer
        if self.states is None and (buffer.full or buffer.pos >= 256):
            obs = buffer.observations
            if isinstance(obs, dict):
                self.states = {k: th.as_tensor(v[:256, 0], device=self.model.device) for k, v in obs.items()}
            else:
                self.states = th.as_tensor(obs[:256, 0], device=self.model.device)
        return self.states

    def measure(self) -> dict[str, Any]:
        model = self.model
        point: dict[str, Any] = {"steps": self.num_timesteps, "alpha": alpha_of(model)}
        if np.isfinite(self._low):
            point.update(alpha_min=self._low, alpha_max=self._high)
        obs = self._fixed_states()
        if obs is not None:
            with th.no_grad():
                if isinstance(model.policy, AttentionPolicy):
                    dist = model.actor.get_distribution(obs)
                    dist.sample()
                    point["entropy"] = float(-dist.log_prob_of_sample().mean())
                    point["inner_entropy"] = float(-dist.inner_log_prob_of_sample().mean())
                    weights = model.policy.knowledge_weights(obs)
                    point["weights"] = {name: float(np.mean(w)) for name, w in weights.items()}
                else:
                    _, log_prob = model.actor.action_log_prob(obs)
                    point["entropy"] = point["inner_entropy"] = float(-log_prob.mean())
        if hasattr(model, "handover_open"):
            point["handover_open"] = bool(model.handover_open)
            for kind, returns in model.handover_returns.items():  # its last measured episodes, each kind
                if returns:
                    point[f"handover_{kind}_return"] = float(np.mean(returns))
        self.eval_env.seed(self.eval_seed)
        result = evaluate(model, self.eval_env, self.episodes, deterministic=True)
        point.update({"return": result.mean_return, "success": result.success_rate})
        return point


def _unweight(actor: Any) -> None:
    """SAC's losses read the inner policy's log-density at its own draw, whatever its weight."""

    def action_log_prob(obs: Any) -> tuple[th.Tensor, th.Tensor]:
        dist = actor.get_distribution(obs)
        actions = dist.sample()
        return actions, dist.inner_log_prob_of_sample()

    actor.action_log_prob = action_log_prob


def cell_path(out: Path, task: str, variant: str, seed: int) -> Path:
    return out / "cells" / f"{task}-{variant}-{seed}.json"


def run_cell(task: str, variant: str, seed: int, steps: int, every: int, episodes: int) -> dict[str, Any]:
    cfg = config_for(task, variant, seed, steps)
    set_threads(cfg.compute.threads)  # one torch thread, as `kgrl train` runs
    train_env = make_env(env_spec(cfg), n_envs=1, seed=seed)
    model = build_model(cfg, train_env)
    if variant == "inner_unweighted":
        _unweight(model.actor)
    eval_seed = seed + EVAL_SEED_OFFSET
    eval_env = make_env(env_spec(cfg), n_envs=min(episodes, 5), seed=eval_seed)
    probe = Probe(eval_env, eval_seed, every, episodes, list(cfg.knowledge))
    start = time.perf_counter()
    model.learn(steps, callback=probe)
    seconds = time.perf_counter() - start
    knowledge_alone = None
    if cfg.knowledge:
        alone = build_model(
            resolve_config(env=cfg.env, algo="sac", overrides={"method": "bc", "knowledge": cfg.knowledge}), eval_env
        )
        eval_env.seed(eval_seed)
        knowledge_alone = evaluate(alone, eval_env, episodes, deterministic=True).mean_return
    eval_env.close()
    train_env.close()
    return {
        "task": task,
        "variant": variant,
        "seed": seed,
        "steps": steps,
        "seconds": seconds,
        "machine": cpu_model(),
        "date": time.strftime("%Y-%m-%d"),
        "knowledge_alone_return": knowledge_alone,
        "config": {
            "entropy_of": cfg.head.entropy_of,
            "attention_entropy": cfg.head.attention_entropy,
            "inner_sac": cfg.extras.inner_sac,
            "shared_temperature": cfg.extras.shared_temperature,
        },
        "curve": probe.points,
    }


SETTINGS = ("method", "entropy_of", "attention_entropy", "inner_sac", "handover", "shared_temperature")


def is_preset(task: str, variant: str) -> bool:
    """Whether the variant is what the SAC preset itself runs on the task, with its knowledge."""
    if variant == "inner_unweighted":  # the same config as ``inner``, with a patched actor
        return False
    t = TASKS[task]
    ours = config_for(task, variant, seed=0, steps=t["steps"])
    preset = resolve_config(env=t["env"], algo="sac", overrides={"knowledge": list(t["knowledge"])})
    return all(ours.get(k) == preset.get(k) for k in SETTINGS)


def handover_opened(cell: dict[str, Any]) -> str:
    """The first point from which the handover stayed open to the end: ``-`` without a handover, ``never``."""
    flags = [p.get("handover_open") for p in cell["curve"]]
    if not any(f is not None for f in flags) or not cell["config"].get("inner_sac"):
        return "-"
    if not flags[-1]:
        return "never"
    first = len(flags) - 1
    while first > 0 and flags[first - 1]:  # back over the open points to the last one closed
        first -= 1
    return f"{cell['curve'][first]['steps']:,}"


def targets(cells: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The benchmark's targets, one row per (task, variant): each checked on every seed present."""
    rows = []
    for task, variant in dict.fromkeys((c["task"], c["variant"]) for c in cells):
        cs = [c for c in cells if c["task"] == task and c["variant"] == variant]
        lo = min(min(p.get("alpha_min", p["alpha"]) for p in c["curve"]) for c in cs)
        hi = max(max(p.get("alpha_max", p["alpha"]) for p in c["curve"]) for c in cs)
        row: dict[str, Any] = {
            "task": task,
            "variant": variant,
            "seeds": sorted(c["seed"] for c in cs),
            "steps": [c["steps"] for c in cs],  # per seed: a row may hold cells of different lengths
            "alpha_range": [lo, hi],
            "alpha_bounded": bool(ALPHA_BOUNDS[0] <= lo and hi <= ALPHA_BOUNDS[1]),
            "final_return": [c["curve"][-1]["return"] for c in cs],
            "preset": is_preset(task, variant),
        }
        if variant == "sac":
            pass  # plain SAC: the baseline the knowledge variants are compared with, no target of its own
        elif task == "mountaincar":
            late = [p["return"] for c in cs for p in c["curve"] if p["steps"] >= 10_000]
            row["min_return_from_10k"] = min(late) if late else None
            row["target"] = "greedy >= 90 at every evaluation from 10k steps"
            row["met"] = bool(late) and min(late) >= 90
        elif task == "pendulum":
            # Each seed against the controller alone on its own evaluation episodes (the same seeds).
            gaps = []
            for c in cs:
                ref = c["knowledge_alone_return"]
                bar = ref - 0.1 * abs(ref)
                gaps += [p["return"] - bar for p in c["curve"] if p["steps"] >= 20_000]
            row["controller_return"] = [c["knowledge_alone_return"] for c in cs]
            row["worst_margin_from_20k"] = min(gaps) if gaps else None
            row["target"] = (
                "greedy within 10% of the controller's return (each seed's own) at every evaluation from 20k"
            )
            row["met"] = bool(gaps) and min(gaps) >= 0
        elif task == "lunarlander":
            # Each seed's last evaluation against 70% of the controller alone, and the mean against plain SAC's.
            finals = [c["curve"][-1]["return"] for c in cs]
            bars = [c["knowledge_alone_return"] - 0.3 * abs(c["knowledge_alone_return"]) for c in cs]
            sac = [c["curve"][-1]["return"] for c in cells if c["task"] == task and c["variant"] == "sac"]
            row["controller_return"] = [c["knowledge_alone_return"] for c in cs]
            row["sac_final_return"] = sac
            row["target"] = "last greedy return >= 70% of the controller's (each seed's own), mean ahead of plain SAC's"
            row["met"] = bool(all(f >= b for f, b in zip(finals, bars)) and sac and np.mean(finals) > np.mean(sac))
        elif task == "fetchreach":
            at = [p["success"] for c in cs for p in c["curve"] if p["steps"] == 20_000]
            row["success_at_20k"] = at
            # The handover's transition shows as a dip between the points, which the target does not see.
            row["lowest_success"] = min(p["success"] for c in cs for p in c["curve"])
            row["target"] = "success 1.00 at 20k steps"
            row["met"] = bool(at) and min(at) >= 1.0
        rows.append(row)
    return rows


def plot(cells: list[dict[str, Any]], path: Path) -> Path:
    from kgrl.plots import plt

    tasks = list(dict.fromkeys(c["task"] for c in cells))
    fig, axes = plt.subplots(len(tasks), 3, figsize=(15, 3.6 * len(tasks)), squeeze=False)
    colours = {v: f"C{i}" for i, v in enumerate(VARIANTS)}
    for row, task in zip(axes, tasks):
        for c in (c for c in cells if c["task"] == task):
            steps = [p["steps"] for p in c["curve"]]
            colour, label = (
                colours[c["variant"]],
                c["variant"]
                if c["seed"] == min(x["seed"] for x in cells if x["task"] == task and x["variant"] == c["variant"])
                else None,
            )
            key = "success" if task == "fetchreach" else "return"
            row[0].plot(steps, [p[key] for p in c["curve"]], color=colour, label=label, alpha=0.8)
            row[1].plot(
                steps, [p.get("alpha_max", p["alpha"]) for p in c["curve"]], color=colour, label=label, alpha=0.8
            )
            knowledge = TASKS[task]["knowledge"]
            row[2].plot(
                steps,
                [sum(p.get("weights", {}).get(k, np.nan) for k in knowledge) for p in c["curve"]],
                color=colour,
                label=label,
                alpha=0.8,
            )
        ref = [
            c["knowledge_alone_return"] for c in cells if c["task"] == task and c["knowledge_alone_return"] is not None
        ]
        if ref and task != "fetchreach":
            row[0].axhline(float(np.mean(ref)), color="grey", lw=0.8, ls="--", label="knowledge alone")
        row[1].axhspan(*ALPHA_BOUNDS, color="green", alpha=0.06)
        row[1].set_yscale("log")
        titles = (
            f"{task}: greedy {'success' if task == 'fetchreach' else 'mean return'}",
            "alpha (largest since the last point)",
            "attention weight on the knowledge",
        )
        for ax, title in zip(row, titles):
            ax.set_title(title)
            ax.set_xlabel("steps")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    fig.suptitle("SAC-KGRL: the entropy temperature by entropy_of, one line per seed")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def write_report(out: Path) -> int:
    cells = [json.loads(p.read_text()) for p in sorted((out / "cells").glob("*.json"))]
    if not cells:
        print(f"no finished cells in {out / 'cells'}; run `python -m benchmarks sac_entropy run ...` first")
        return 1
    rows = targets(cells)
    meta = {
        "command": "python -m benchmarks sac_entropy run --task T --variant V --seed S (each cell), then report",
        "machine": cpu_model(),
        "date": time.strftime("%Y-%m-%d"),
    }
    write_json(out / "sac_entropy.json", {"meta": meta, "targets": rows, "cells": cells})
    plot(cells, out / "sac_entropy.png")
    lines = [
        "# SAC-KGRL's entropy temperature while the agent follows a knowledge",
        "",
        f"Report made on {meta['machine']}, {meta['date']}. Cells: `{meta['command']}`, each on the machine and "
        "date its row names (the minutes are wall time on that machine, under its load then).",
        "",
        f"Alpha is bounded when it stays within [{ALPHA_BOUNDS[0]:g}, {ALPHA_BOUNDS[1]:g}] at every step after"
        " the random warm-up.",
        "",
        "The variant marked *(preset)* is what the SAC preset runs on that task (`sac.yml`).",
        "",
        "| task | variant | seeds | steps, per seed | alpha range | alpha bounded | final greedy return | target "
        "| met |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        finals = ", ".join(f"{x:.1f}" for x in r["final_return"])
        variant = f"{r['variant']} *(preset)*" if r["preset"] else r["variant"]
        lines.append(
            f"| {r['task']} | {variant} | {len(r['seeds'])} | {', '.join(map(str, r['steps']))} | "
            f"{r['alpha_range'][0]:.3g} to {r['alpha_range'][1]:.3g} | {'yes' if r['alpha_bounded'] else 'no'} | "
            f"{finals} | {r.get('target', '')} | {'yes' if r.get('met') else 'no' if 'met' in r else ''} |"
        )
    lowest = [f"{r['variant']} {r['lowest_success']:.2f}" for r in rows if "lowest_success" in r]
    if lowest:
        lines += ["", "FetchReach, the lowest greedy success at any point of any seed: " + ", ".join(lowest) + "."]
    lines += [
        "",
        "Each cell, with the command that trains it:",
        "",
        "| task | variant | seed | steps | minutes | alpha range | greedy return, last | knowledge alone | "
        "handover open from | machine, date | command |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in cells:
        opened = handover_opened(c)
        lo = min(p.get("alpha_min", p["alpha"]) for p in c["curve"])
        hi = max(p.get("alpha_max", p["alpha"]) for p in c["curve"])
        alone = c["knowledge_alone_return"]
        command = f"python -m benchmarks sac_entropy run --task {c['task']} --variant {c['variant']} --seed {c['seed']}"
        command += f" --steps {c['steps']}"
        note = f" ({c['note']})" if c.get("note") else ""
        lines.append(
            f"| {c['task']} | {c['variant']} | {c['seed']} | {c['steps']} | {c['seconds'] / 60:.0f} | "
            f"{lo:.3g} to {hi:.3g} | {c['curve'][-1]['return']:.1f} | "
            f"{'-' if alone is None else f'{alone:.1f}'} | {opened} | {c.get('machine', '?')}, {c.get('date', '?')} | "
            f"`{command}`{note} |"
        )
    lines += ["", "![curves](sac_entropy.png)", ""]
    write_text(out / "sac_entropy.md", "\n".join(lines))
    print("\n".join(lines))
    return 0


def add_run_arguments(r: argparse.ArgumentParser) -> None:
    r.add_argument("--task", choices=list(TASKS), required=True)
    r.add_argument("--variant", choices=list(VARIANTS), required=True)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument(
        "--steps", type=int, default=None, help="training steps (default: the task's; KGRL_MAX_FRAMES caps it)"
    )
    r.add_argument("--every", type=int, default=None, help="steps between points (default: the task's)")
    r.add_argument("--episodes", type=int, default=5, help="greedy evaluation episodes per point")
    add_report_arguments(r)


def add_report_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="bench-results/sac_entropy", help="the cells' folder (default %(default)s)")


def report(args: argparse.Namespace) -> int:
    return write_report(Path(args.out))


def _made(args: argparse.Namespace) -> dict[str, Any]:
    task = TASKS[args.task]
    steps, every = cap_frames(args.steps or task["steps"]), args.every or task["every"]
    cell = run_cell(args.task, args.variant, args.seed, steps, every, args.episodes)
    last = cell["curve"][-1]
    print(
        f"{args.task} {args.variant} seed {args.seed}: return {last['return']:.1f}, alpha {last['alpha']:.3g}, "
        f"{cell['seconds']:.0f} s"
    )
    return cell


def run(args: argparse.Namespace) -> int:
    """One cell (``--task``, ``--variant``, ``--seed``): skipped when its file is written already."""
    path = cell_path(Path(args.out), args.task, args.variant, args.seed)
    run_cells([Cell(f"{args.task} {args.variant} seed {args.seed}", path, partial(_made, args))])
    return 0


if __name__ == "__main__":
    sys.exit(alias_main("sac_entropy"))
