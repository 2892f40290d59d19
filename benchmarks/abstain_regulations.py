"""Regulations and abstention, measured: lava rules four ways, and abstaining rules against the paper's.

``python -m benchmarks.abstain_regulations run [--parts lava,doorkey,pickandplace] [--seeds N] [--frames F]
[--out DIR]`` trains every (part, env, method, seed) cell (a cell already written is skipped, so an
interrupted sweep goes on where it stopped); ``report [--out DIR]`` reads the cells back and writes
``abstain_regulations.md``, ``.json`` and ``.png`` there.

- **lava** (MiniGrid LavaGapS5 and LavaCrossingS9N1): plain PPO; PPO-KGRL with the lava rule as a
  suggestion (knowledge ``lava_rule``: a mask of the actions that do not step onto lava, the paper's
  semantics); PPO-KGRL with it as a regulation (``no_lava``, no knowledge); sb3-contrib's MaskablePPO with
  the same mask computed from the env's grid (``ActionMasker``). Skipped with a note where sb3-contrib
  is not installed.
- **doorkey** (MiniGrid DoorKey-8x8): PPO-KGRL with the three built-in rules, the paper's semantics
  against their abstaining variants (``*_abstain``), with the attention curves.
- **pickandplace** (FetchPickAndPlace-v4, the scaled preset's settings): SAC-KGRL with KG1 and KG2,
  the paper's against abstaining, and plain SAC. At the preset's budget a cell outlasts a sitting, so the
  same comparison is also a resumable sweep: ``kgrl reproduce benchmarks/experiments/abstain_pickandplace.yml``.

Per cell: lava deaths while training and in the evaluation after it (episodes that end on lava: reward
0 and not truncated), frames until the mean return of the last 100 training episodes (at least 20)
reached 0.9 (``never`` within the budget otherwise; Fetch: the success rate), the final evaluation, and
the mean attention weights at each rollout. Every cell uses the presets' hyperparameters; ``--frames``
sets the budget of every cell (the presets' budgets are far beyond a 2-core machine: say which you ran).
"""

from __future__ import annotations

import argparse
import collections
import functools
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

import kgrl
from benchmarks.harness import Cell, alias_main, command, provenance, run_cells, write_json, write_text
from kgrl.budget import cap_frames
from kgrl.callbacks import AttentionLogger
from kgrl.experiments.build import EVAL_SEED_OFFSET, algo_kwargs_for, build_model, env_spec, policy_kwargs_for
from kgrl.experiments.config import resolve_config

OUT = "bench-results/abstain_regulations"  # --out docs/results/abstain_regulations updates the docs' record

LAVA, FORWARD, N_ACTIONS = 9, 2, 7  # minigrid.core.constants.OBJECT_TO_IDX["lava"], Actions.forward
THRESHOLD = 0.9
LAVA_ENVS = ("MiniGrid-LavaGapS5-v0", "MiniGrid-LavaCrossingS9N1-v0")
DOORKEY = "MiniGrid-DoorKey-8x8-v0"
PICKANDPLACE = "FetchPickAndPlace-v4"
PNP_PRESET = Path(kgrl.__file__).parent / "experiments" / "presets" / "fetch_pickandplace_scaled.yml"
RULES = ["get_key", "open_door", "go_to_goal"]
FETCH_RULES = ["move_to_goal", "move_to_object"]


def _lava_ahead(obs: th.Tensor) -> th.Tensor:
    img = obs["image"] if isinstance(obs, dict) else obs
    v = img.shape[-1]
    return img[:, 0, v // 2, v - 2] == LAVA  # the cell right in front of the agent (kgrl.knowledge.minigrid)


@kgrl.regulation("no_lava", n_actions=N_ACTIONS)
def no_lava(obs: th.Tensor) -> th.Tensor:
    """Never step forward onto lava."""
    allowed = th.ones(obs.shape[0], N_ACTIONS, dtype=th.bool, device=obs.device)
    allowed[:, FORWARD] = ~_lava_ahead(obs)
    return allowed


@kgrl.knowledge("lava_rule", kind="mask", n_actions=N_ACTIONS)
def lava_rule(obs: th.Tensor) -> th.Tensor:
    """The lava rule as a suggestion: every action but forward where lava is ahead (uniform elsewhere)."""
    return no_lava.fn(obs).float()


# (part, method label) -> what the cell trains
METHODS: dict[str, dict[str, dict[str, Any]]] = {
    "lava": {
        "PPO": {"method": "rl"},
        "PPO-KGRL (rule as suggestion)": {"method": "kgrl", "knowledge": ["lava_rule"]},
        "PPO-KGRL (rule as regulation)": {"method": "kgrl", "knowledge": [], "regulations": ["no_lava"]},
        "MaskablePPO (mask from the env)": {"method": "rl", "maskable": True},
    },
    "doorkey": {
        "PPO-KGRL (paper's rules)": {"method": "kgrl", "knowledge": RULES},
        "PPO-KGRL (abstaining rules)": {"method": "kgrl", "knowledge": [f"{r}_abstain" for r in RULES]},
    },
    "pickandplace": {
        "SAC": {"method": "rl"},
        "SAC-KGRL (paper's rules)": {"method": "kgrl", "knowledge": FETCH_RULES},
        "SAC-KGRL (abstaining rules)": {"method": "kgrl", "knowledge": [f"{r}_abstain" for r in FETCH_RULES]},
    },
}
ENVS = {"lava": LAVA_ENVS, "doorkey": (DOORKEY,), "pickandplace": (PICKANDPLACE,)}


def _in_lava(reward: float, done: bool, info: dict) -> bool:
    """A MiniGrid episode that ends untruncated with reward 0 ended on lava (reaching the goal pays more)."""
    return bool(done) and float(reward) == 0.0 and not info.get("TimeLimit.truncated", False)


class Tracker(BaseCallback):
    """Lava deaths, the training curve (mean of the last 100 episodes) and the attention, while training."""

    def __init__(self, attention: AttentionLogger | None, lava: bool, success: bool):
        super().__init__()
        self.attention, self.lava, self.success = attention, lava, success
        self.deaths = self.episodes = 0
        self.recent: collections.deque[float] = collections.deque(maxlen=100)
        self.reached: int | None = None
        self.curve: list[tuple[int, float]] = []
        self.weights: list[dict[str, Any]] = []

    def _on_step(self) -> bool:
        for r, d, info in zip(self.locals["rewards"], self.locals["dones"], self.locals["infos"]):
            if not d:
                continue
            self.episodes += 1
            self.deaths += self.lava and _in_lava(r, d, info)
            score = float(info.get("is_success", 0.0)) if self.success else float(info["episode"]["r"])
            self.recent.append(score)
            if self.reached is None and len(self.recent) >= 20 and np.mean(self.recent) >= THRESHOLD:
                self.reached = int(self.num_timesteps)
        return True

    def _on_rollout_end(self) -> None:
        if self.recent:
            self.curve.append((int(self.num_timesteps), float(np.mean(self.recent))))
        if self.attention is not None and self.attention.last:
            point = {"frames": int(self.num_timesteps), **self.attention.last, **self.attention.last_removed}
            self.weights.append(point)


def _env_mask(env: Any) -> np.ndarray:
    """The lava rule from the env's own grid, for MaskablePPO's ActionMasker."""
    u = env.unwrapped
    cell = u.grid.get(*u.front_pos)
    allowed = np.ones(N_ACTIONS, dtype=bool)
    allowed[FORWARD] = cell is None or cell.type != "lava"
    return allowed


def _maskable(cfg: Any, n_envs: int, seed: int) -> tuple[Any, Any]:
    from sb3_contrib import MaskablePPO
    from sb3_contrib.common.wrappers import ActionMasker
    from stable_baselines3.common.env_util import make_vec_env

    from kgrl.envs.factory import make_single_env

    spec = env_spec(cfg)
    env = make_vec_env(lambda: ActionMasker(make_single_env(spec), _env_mask), n_envs=n_envs, seed=seed)
    pk = policy_kwargs_for(cfg, env.observation_space)
    model = MaskablePPO("CnnPolicy", env, policy_kwargs=pk, seed=seed, verbose=0, **algo_kwargs_for(cfg, env))
    return model, env


def _evaluate(model: Any, cfg: Any, episodes: int, maskable: bool, success: bool) -> dict[str, float]:
    """Sampled on MiniGrid (the presets' evaluation), greedy on Fetch; lava deaths counted."""
    from kgrl.envs import make_env

    deterministic = success  # Fetch presets evaluate greedily, MiniGrid's sample
    env = make_env(env_spec(cfg), n_envs=1, seed=cfg.seed + EVAL_SEED_OFFSET)
    if maskable:
        from sb3_contrib.common.wrappers import ActionMasker
        from stable_baselines3.common.vec_env import DummyVecEnv

        from kgrl.envs.factory import make_single_env

        env.close()
        spec = env_spec(cfg)
        env = DummyVecEnv([lambda: ActionMasker(make_single_env(spec), _env_mask)])
        env.seed(cfg.seed + EVAL_SEED_OFFSET)
    obs, scores, deaths, ret = env.reset(), [], 0, 0.0
    while len(scores) < episodes:
        kwargs = {"action_masks": np.stack(env.env_method("action_masks"))} if maskable else {}
        action, _ = model.predict(obs, deterministic=deterministic, **kwargs)
        obs, reward, done, info = env.step(action)
        ret += float(reward[0])
        if done[0]:
            deaths += _in_lava(reward[0], done[0], info[0])
            scores.append(float(info[0].get("is_success", 0.0)) if success else ret)
            ret = 0.0
    env.close()
    return {"mean": float(np.mean(scores)), "lava_deaths": deaths, "episodes": episodes}


def run_cell(part: str, env_id: str, label: str, seed: int, frames: int, eval_episodes: int) -> dict[str, Any]:
    from kgrl.envs import make_env
    from kgrl.machine import cpu_model

    spec = METHODS[part][label]
    algo = "sac" if part == "pickandplace" else "ppo"
    overrides = {k: v for k, v in spec.items() if k in ("method", "knowledge", "regulations")}
    overrides.update(seed=seed, timesteps=frames)
    if part == "pickandplace":
        cfg = resolve_config(PICKANDPLACE, "sac", config_file=PNP_PRESET, overrides=overrides)
    else:
        cfg = resolve_config(env_id, algo, overrides=overrides)
    success = part == "pickandplace"
    start = time.time()
    if spec.get("maskable"):
        model, env = _maskable(cfg, cfg.envs.n_envs, seed)
    else:
        env = make_env(env_spec(cfg), n_envs=cfg.envs.n_envs, seed=seed)
        model = build_model(cfg, env)
    attention = AttentionLogger(every=1000) if cfg.method == "kgrl" else None
    tracker = Tracker(attention, lava=part == "lava", success=success)
    model.learn(frames, callback=[c for c in (attention, tracker) if c is not None])
    env.close()
    final = _evaluate(model, cfg, eval_episodes, bool(spec.get("maskable")), success)
    return {
        "part": part,
        "env": env_id,
        "method": label,
        "seed": seed,
        "frames": frames,
        "train_lava_deaths": tracker.deaths,
        "train_episodes": tracker.episodes,
        "frames_to_0.9": tracker.reached,
        "final": final,
        "curve": tracker.curve,
        "weights": tracker.weights,
        "seconds": round(time.time() - start, 1),
        "machine": f"{cpu_model()}, {os.cpu_count()} cores",
        "date": time.strftime("%Y-%m-%d"),
    }


def _cell_path(out: Path, part: str, env_id: str, label: str, seed: int) -> Path:
    slug = "".join(c if c.isalnum() else "-" for c in f"{env_id}_{label}").strip("-")
    return out / "cells" / part / f"{slug}_s{seed}.json"


def _made(part: str, env_id: str, label: str, seed: int, args: argparse.Namespace) -> dict[str, Any]:
    cell = run_cell(part, env_id, label, seed, args.frames, args.eval_episodes)
    cell["command"] = command()
    deaths = (
        f"lava deaths {cell['train_lava_deaths']} in {cell['train_episodes']} training episodes, "
        f"{cell['final']['lava_deaths']} in evaluation; "
        if part == "lava"
        else f"{cell['train_episodes']} training episodes; "
    )
    print(
        f"{part} {env_id} {label} s{seed}: {deaths}frames to 0.9 {cell['frames_to_0.9']}; "
        f"final {cell['final']['mean']:.3f} ({cell['seconds']} s)",
        flush=True,
    )
    return cell


def cells(args: argparse.Namespace, has_maskable: bool) -> list[Cell]:
    """Every (part, env, method, seed) cell the options select, as the harness runs them."""
    out = Path(args.out)
    envs = set(args.envs.split(",")) if args.envs else None
    found = []
    for part in args.parts.split(","):
        for env_id in (e for e in ENVS[part] if envs is None or e in envs):
            for label, spec in METHODS[part].items():
                if spec.get("maskable") and not has_maskable:
                    continue
                if args.methods and not any(m in label for m in args.methods.split(",")):
                    continue
                for seed in range(args.seeds):
                    make = functools.partial(_made, part, env_id, label, seed, args)
                    found.append(
                        Cell(f"{part} {env_id} {label} s{seed}", _cell_path(out, part, env_id, label, seed), make)
                    )
    return found


def run(args: argparse.Namespace) -> int:
    args.frames = cap_frames(args.frames)
    th.set_num_threads(1)
    try:
        import sb3_contrib  # noqa: F401

        has_maskable = True
    except ImportError:
        has_maskable = False
        print("sb3-contrib is not installed: the MaskablePPO cells are skipped (pip install 'kgrl[contrib]')")
    run_cells(cells(args, has_maskable))
    return 0


def _summary(cells: list[dict[str, Any]]) -> list[dict[str, Any]]:
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = collections.defaultdict(list)
    for c in cells:
        groups[(c["part"], c["env"], c["method"])].append(c)
    rows = []
    for (part, env_id, label), cs in groups.items():
        cs.sort(key=lambda c: c["seed"])
        reached = [c["frames_to_0.9"] for c in cs]
        rows.append(
            {
                "part": part,
                "env": env_id,
                "method": label,
                "seeds": len(cs),
                "frames": cs[0]["frames"],
                "train_lava_deaths": [c["train_lava_deaths"] for c in cs],
                "train_episodes": [c["train_episodes"] for c in cs],
                "eval_lava_deaths": [c["final"]["lava_deaths"] for c in cs],
                "eval_episodes": cs[0]["final"]["episodes"],
                "frames_to_0.9": reached,
                "final_mean": float(np.mean([c["final"]["mean"] for c in cs])),
                "order": (list(METHODS).index(part), env_id, list(METHODS[part]).index(label)),
            }
        )
    rows.sort(key=lambda r: r.pop("order"))
    return rows


def _fmt(xs: list[Any]) -> str:
    return ", ".join("never" if x is None else f"{x:,}" for x in xs)


def markdown(rows: list[dict[str, Any]], commands: list[str], machines: list[str], seconds: float) -> str:
    lines = [
        "# Regulations and abstention, measured",
        "",
        f"Machines and dates: {'; '.join(machines)}. {seconds / 60:.1f} minutes (wall) of training and "
        "evaluation in all. Commands:",
        "",
        *[f"    {c}" for c in commands],
        "",
        "Per seed, comma-separated. Lava deaths: episodes that ended on lava. Frames to 0.9: the first frame "
        "at which the mean return (Fetch: success rate) of the last 100 training episodes reached 0.9; never "
        "within the budget otherwise. Final: the evaluation after training (MiniGrid sampled, Fetch greedy), "
        "mean over the seeds.",
        "",
        "| part | env | method | seeds | frames each | lava deaths, training (of episodes) | lava deaths, "
        "evaluation | frames to 0.9 | final |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        train = ", ".join(f"{d} ({e})" for d, e in zip(r["train_lava_deaths"], r["train_episodes"]))
        evals = ", ".join(f"{d}/{r['eval_episodes']}" for d in r["eval_lava_deaths"])
        lava = r["part"] == "lava"
        lines.append(
            f"| {r['part']} | {r['env']} | {r['method']} | {r['seeds']} | {r['frames']:,} | "
            f"{train if lava else '-'} | {evals if lava else '-'} | {_fmt(r['frames_to_0.9'])} | "
            f"{r['final_mean']:.3f} |"
        )
    return "\n".join(lines) + "\n"


def _death_bars(ax: Any, cells: list[dict[str, Any]], labels: list[str]) -> None:
    """Lava deaths while training, per method: the mean over seeds as a bar, each seed as a dot."""
    for i, label in enumerate(labels):
        deaths = [c["train_lava_deaths"] for c in cells if c["method"] == label]
        if not deaths:
            continue
        mean = float(np.mean(deaths))
        ax.bar(i, mean, color=f"C{i}", alpha=0.6)
        ax.plot([i] * len(deaths), deaths, "k.", ms=4)
        ax.annotate(f"{mean:.0f}", (i, mean), ha="center", va="bottom", fontsize="small")
    short = [
        label.split(" (")[0] if "rule as" not in label else label.split("rule as ")[1].rstrip(")") for label in labels
    ]
    ax.set_xticks(range(len(labels)), short, fontsize="small")
    ax.set_ylabel("lava deaths while training (per seed)")


def plot(cells: list[dict[str, Any]], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = sorted({(c["part"], c["env"]) for c in cells}, key=lambda p: (list(METHODS).index(p[0]), p[1]))
    weight_panels = [p for p in panels if p[0] != "lava"]
    fig, axes = plt.subplots(2, len(panels), figsize=(4.6 * len(panels), 6.4), squeeze=False)
    for j, (part, env_id) in enumerate(panels):
        ax = axes[0][j]
        for i, label in enumerate(METHODS[part]):
            for c in (c for c in cells if c["part"] == part and c["env"] == env_id and c["method"] == label):
                if c["curve"]:
                    xs, ys = zip(*c["curve"])
                    ax.plot(xs, ys, color=f"C{i}", lw=1, label=label if c["seed"] == 0 else None)
        ax.axhline(THRESHOLD, color="grey", lw=0.5)
        ax.set_title(env_id.replace("MiniGrid-", ""), fontsize="small")
        ax.set_xlabel("frames")
        ax.set_ylabel("success rate" if part == "pickandplace" else "mean return (last 100)")
        ax.legend(fontsize="x-small")
        ax = axes[1][j]
        if (part, env_id) not in weight_panels:
            _death_bars(ax, [c for c in cells if c["part"] == part and c["env"] == env_id], list(METHODS[part]))
            continue
        for i, label in enumerate(METHODS[part]):
            for c in (c for c in cells if c["part"] == part and c["env"] == env_id and c["method"] == label):
                if not c["weights"]:
                    continue
                xs = [w["frames"] for w in c["weights"]]
                ax.plot(xs, [w["inner"] for w in c["weights"]], color=f"C{i}", lw=1, ls="--")
                ax.plot(
                    xs,
                    [1 - w["inner"] for w in c["weights"]],
                    color=f"C{i}",
                    lw=1,
                    label=f"{label}: knowledge (solid), inner (dashed)" if c["seed"] == 0 else None,
                )
        ax.set_xlabel("frames")
        ax.set_ylabel("mean attention weight")
        ax.set_ylim(-0.02, 1.02)
        ax.legend(fontsize="x-small")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def report(args: argparse.Namespace) -> int:
    out = Path(args.out)
    cells = [json.loads(p.read_text()) for p in sorted((out / "cells").rglob("*.json"))]
    if not cells:
        print(f"no cells under {out / 'cells'}: run `python -m benchmarks abstain_regulations run --out {out}` first")
        return 1
    rows = _summary(cells)
    commands = sorted({c.get("command", "python -m benchmarks abstain_regulations run") for c in cells})
    # cells written before they recorded their machine say so rather than borrow this one's
    machines = sorted({f"{c.get('machine', 'machine not recorded')} ({c.get('date', 'undated')})" for c in cells})
    seconds = sum(c["seconds"] for c in cells)
    write_text(out / "abstain_regulations.md", markdown(rows, commands, machines, seconds))
    write_json(out / "abstain_regulations.json", {"rows": rows, "report": provenance()})
    plot(cells, out / "abstain_regulations.png")
    print((out / "abstain_regulations.md").read_text())
    return 0


def add_run_arguments(r: argparse.ArgumentParser) -> None:
    r.add_argument("--parts", default="lava,doorkey,pickandplace")
    r.add_argument("--envs", default=None, help="only these env ids (comma-separated)")
    r.add_argument("--methods", default=None, help="only the methods whose label contains one of these")
    r.add_argument("--seeds", type=int, default=3)
    r.add_argument("--frames", type=int, default=50_000, help="frames of every cell (KGRL_MAX_FRAMES caps it)")
    r.add_argument("--eval-episodes", type=int, default=50)
    r.add_argument("--out", default=OUT, help=f"where the cells and the report go (default {OUT})")


def add_report_arguments(rep: argparse.ArgumentParser) -> None:
    rep.add_argument("--out", default=OUT, help=f"the cells' directory (default {OUT})")


if __name__ == "__main__":
    sys.exit(alias_main("abstain_regulations"))
