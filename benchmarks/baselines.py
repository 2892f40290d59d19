"""The paper's baselines beside KGRL: BC, RL, RL+BC, KGRL, and the authors' A2T and KoGuN.

``python -m benchmarks baselines run [--envs ...] [--methods ...] [--seeds N] [--out DIR]`` trains every
(env, method, seed) cell with ``kgrl train``'s runner on the presets' budgets (runs already finished are
skipped, so an interrupted sweep goes on where it stopped); ``python -m benchmarks baselines report
[--out DIR]`` reads them back and writes ``baselines.md``, ``baselines.json`` and ``baselines.png``.

What the table reports, per cell over its seeds:
- frames (steps) to 0.9: the first frame count at which the curve reached 0.9. The curve is the run's
  periodic evaluation where ``run --eval-every N`` wrote one (``RUN_DIR/evaluations.jsonl``: mean return,
  or success rate on Fetch), else the training curve: the mean return of the last 100 training episodes
  (MiniGrid), or their success rate (Fetch), as SB3 logs them. BC trains nothing: 0 if its own
  evaluation reaches 0.9, else never.
- final: the evaluation ``kgrl train`` ran after training (100 episodes; sampled actions on MiniGrid,
  greedy on Fetch, as the presets say): mean return (MiniGrid) or success rate (Fetch).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from functools import partial
from pathlib import Path
from typing import Any

from benchmarks.harness import Cell, alias_main, provenance, run_cells, write_json, write_text
from kgrl.callbacks import read_curve  # what kgrl train's --eval-every writes
from kgrl.experiments.run_dir import RunDir

MINIGRID = ("MiniGrid-DoorKey-5x5-v0", "MiniGrid-Unlock-v0")
FETCH = ("FetchReach-v4",)
# label -> (algo, overrides); the algo is the env family's (PPO on MiniGrid, SAC on Fetch).
METHODS: dict[str, dict[str, Any]] = {
    "BC": {"method": "bc"},
    "RL": {"method": "rl"},
    "RL+BC": {"method": "rl+bc"},
    "KGRL": {"method": "kgrl"},
    "KGRL (paper's SAC)": {"method": "kgrl", "inner_sac": False},
    "A2T": {"method": "a2t"},
    "KoGuN": {"method": "kogun"},
}
DEFAULT_METHODS = {"minigrid": ("BC", "RL", "RL+BC", "KGRL", "A2T", "KoGuN"), "fetch": ("BC", "RL", "RL+BC", "KGRL")}
THRESHOLD = 0.9


def _family(env: str) -> str:
    return "fetch" if env.startswith("Fetch") else "minigrid"


def _name(env: str, label: str, algo: str) -> str:
    """How the paper names a method: PPO, PPO-BC, PPO-KGRL, SAC-BC, BC, ..."""
    if label == "BC":
        return "BC"
    a = algo.upper()
    return {
        "RL": a,
        "RL+BC": f"{a}-BC",
        "KGRL": f"{a}-KGRL",
        "KGRL (paper's SAC)": f"{a}-KGRL (paper's: no inner_sac)",
    }.get(label, f"{a}-{label}")


def _slug(label: str) -> str:
    return label.lower().replace("+", "_").replace(" ", "_").replace("(", "").replace(")", "").replace("'", "")


def _train(env: str, label: str, seed: int, run_dir: Path, args: argparse.Namespace) -> None:
    from kgrl.experiments.config import resolve_config
    from kgrl.experiments.runner import train

    algo = "sac" if _family(env) == "fetch" else "ppo"
    curve = {"eval_every": args.eval_every, "eval_curve_episodes": args.eval_episodes} if args.eval_every else {}
    overrides = {**METHODS[label], "seed": seed, "threads": 1, "timesteps": args.timesteps, **curve}
    cfg = resolve_config(env=env, algo=algo, overrides=overrides)
    start = time.perf_counter()
    _, result = train(cfg, run_dir, progress_bar=False, overwrite=True)
    print(f"  {cfg.timesteps} frames in {time.perf_counter() - start:.0f} s; {result.summary()}", flush=True)


def run(args: argparse.Namespace) -> int:
    """Every (env, method, seed) cell: a ``kgrl train`` run directory, skipped once it is finished."""
    out = Path(args.out)
    run_cells(
        Cell(
            f"{env} {label} seed {seed}",
            out / env / f"{_slug(label)}_s{seed}",
            partial(_train, env, label, seed, out / env / f"{_slug(label)}_s{seed}", args),
            done=lambda run_dir: RunDir(run_dir).is_finished(),
        )
        for env in args.envs
        for label in (args.methods or DEFAULT_METHODS[_family(env)])
        for seed in range(args.seeds)
    )
    return 0


def frames_to(progress: Path, column: str, threshold: float) -> int | None:
    """The first logged frame count where ``column`` reached ``threshold`` (None: never)."""
    import pandas as pd

    if not progress.is_file() or progress.stat().st_size == 0:
        return None
    df = pd.read_csv(progress)
    if column not in df:
        return None
    hit = df[df[column] >= threshold]
    return None if hit.empty else int(hit["time/total_timesteps"].iloc[0])


def read_cells(out: Path) -> list[dict[str, Any]]:
    """One record per finished run under ``out``."""

    rows = []
    for env_dir in sorted(p for p in out.iterdir() if p.is_dir()):
        for run_dir in sorted(p for p in env_dir.iterdir() if p.is_dir() and RunDir(p).is_finished()):
            cfg = RunDir(run_dir).read_config()
            label = next(
                lab
                for lab, o in METHODS.items()
                if o["method"] == cfg.method and o.get("inner_sac", cfg.extras.inner_sac) == cfg.extras.inner_sac
            )
            fetch = _family(cfg.env) == "fetch"
            ev = json.loads((run_dir / "eval.json").read_text())
            final = ev["success_rate"] if fetch else ev["mean_return"]
            curve = "training episodes (last 100)"
            if cfg.method == "bc":
                curve = "none: trains nothing (its own evaluation)"
                reached = 0 if final >= THRESHOLD else None
            elif RunDir(run_dir).evaluations.is_file():
                curve = "periodic evaluation"
                key = "success_rate" if fetch else "mean_return"
                points = read_curve(RunDir(run_dir).evaluations)
                reached = next((p["frames"] for p in points if p[key] >= THRESHOLD), None)
            else:
                column = "rollout/success_rate" if fetch else "rollout/ep_rew_mean"
                reached = frames_to(run_dir / "progress.csv", column, THRESHOLD)
            rows.append(
                {
                    "env": cfg.env,
                    "method": _name(cfg.env, label, cfg.algo),
                    "label": label,
                    "seed": cfg.seed,
                    "budget": cfg.timesteps,
                    "frames_to_0.9": reached,
                    "final": final,
                    "metric": "success rate" if fetch else "mean return",
                    "deterministic_eval": ev["deterministic"],
                    "curve": curve,
                    "run_dir": str(run_dir),
                }
            )
    return rows


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["env"], r["method"]), []).append(r)
    table = []
    for (env, method), rs in groups.items():
        reached = [r["frames_to_0.9"] for r in rs]
        values = sorted(float("inf") if f is None else f for f in reached)
        median = statistics.median(values)
        finals = [r["final"] for r in rs]
        table.append(
            {
                "env": env,
                "method": method,
                "seeds": len(rs),
                "budget": max(r["budget"] for r in rs),
                "frames_to_0.9_per_seed": reached,
                "frames_to_0.9_median": None if median == float("inf") else int(median),
                "reached": sum(f is not None for f in reached),
                "final_mean": float(sum(finals) / len(finals)),
                "final_min": float(min(finals)),
                "metric": rs[0]["metric"],
                "curve": rs[-1]["curve"],
                "order": (env, list(METHODS).index(rs[0]["label"])),
            }
        )
    table.sort(key=lambda row: row.pop("order"))
    return table


def _fmt_frames(f: int | None) -> str:
    return "never" if f is None else f"{f:,}"


def markdown(table: list[dict[str, Any]], command: str) -> str:
    from kgrl.machine import cpu_model

    lines = [
        f"Command: `{command}`; machine: {cpu_model()}, {os.cpu_count()} cores; {time.strftime('%Y-%m-%d')}.",
        "",
        "| env | method | seeds | frames to 0.9 (median; per seed) | reached | final (mean; min) | budget "
        "| curve read |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in table:
        per_seed = ", ".join(_fmt_frames(f) for f in row["frames_to_0.9_per_seed"])
        lines.append(
            f"| {row['env']} | {row['method']} | {row['seeds']} | {_fmt_frames(row['frames_to_0.9_median'])}; "
            f"{per_seed} | {row['reached']}/{row['seeds']} | {row['metric']} {row['final_mean']:.3f}; "
            f"{row['final_min']:.3f} | {row['budget']:,} | {row['curve']} |"
        )
    return "\n".join(lines) + "\n"


def plot(rows: list[dict[str, Any]], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    envs = sorted({r["env"] for r in rows})
    fig, axes = plt.subplots(1, len(envs), figsize=(5.5 * len(envs), 3.8), squeeze=False)
    colours: dict[str, Any] = {}
    for ax, env in zip(axes[0], envs):
        for r in (r for r in rows if r["env"] == env):
            colour = colours.setdefault(r["method"], f"C{len(colours)}")
            if r["label"] == "BC":
                ax.axhline(r["final"], color=colour, ls="--", lw=1, label=r["method"] if r["seed"] == 0 else None)
                continue
            label = r["method"] if r["seed"] == 0 else None
            evaluations = RunDir(r["run_dir"]).evaluations
            if evaluations.is_file():
                points = read_curve(evaluations)
                key = "success_rate" if r["metric"] == "success rate" else "mean_return"
                xs, ys = [p["frames"] for p in points], [p[key] for p in points]
            else:
                df = pd.read_csv(Path(r["run_dir"]) / "progress.csv")
                column = "rollout/success_rate" if r["metric"] == "success rate" else "rollout/ep_rew_mean"
                df = df.dropna(subset=[column])
                xs, ys = df["time/total_timesteps"], df[column]
            ax.plot(xs, ys, color=colour, lw=1, alpha=0.8, label=label)
        ax.axhline(THRESHOLD, color="grey", lw=0.5)
        ax.set_title(env)
        ax.set_xlabel("frames" if not env.startswith("Fetch") else "steps")
        curve = next((r["curve"] for r in rows if r["env"] == env and r["label"] != "BC"), "")
        ax.set_ylabel(("success rate" if env.startswith("Fetch") else "mean return") + f": {curve}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def report(args: argparse.Namespace) -> int:
    rows = [row for out in args.out for row in read_cells(Path(out))]
    out = Path(args.out[0])
    if not rows:
        print(f"no finished runs under {out}", file=sys.stderr)
        return 1
    table = summarise(rows)
    dest = Path(args.dest or out)
    command = "python -m benchmarks baselines run && python -m benchmarks baselines report"
    write_json(dest / "baselines.json", {"table": table, "runs": rows, "report": provenance()})
    write_text(dest / "baselines.md", markdown(table, command))
    plot(rows, dest / "baselines.png")
    print(markdown(table, command))
    print(f"wrote {dest / 'baselines.md'}, {dest / 'baselines.json'}, {dest / 'baselines.png'}")
    return 0


def add_run_arguments(r: argparse.ArgumentParser) -> None:
    r.add_argument("--envs", nargs="+", default=[*MINIGRID, *FETCH])
    r.add_argument(
        "--methods",
        nargs="+",
        choices=list(METHODS),
        default=None,
        help="default: BC RL RL+BC KGRL A2T KoGuN on MiniGrid, BC RL RL+BC KGRL on Fetch",
    )
    r.add_argument("--seeds", type=int, default=3)
    r.add_argument(
        "--timesteps",
        type=int,
        default=None,
        help="frames of every cell (default: the preset's; KGRL_MAX_FRAMES caps it)",
    )
    r.add_argument("--out", default="bench-results/baselines")
    r.add_argument(
        "--eval-every",
        type=int,
        default=0,
        help="also evaluate every N frames (0: off) into RUN_DIR/evaluations.jsonl, which the report "
        "then reads instead of the training curve",
    )
    r.add_argument("--eval-episodes", type=int, default=20, help="episodes per periodic evaluation")


def add_report_arguments(rep: argparse.ArgumentParser) -> None:
    rep.add_argument("--out", nargs="+", default=["bench-results/baselines"], help="run directories' roots")
    rep.add_argument("--dest", default=None, help="where the report goes (default: --out)")


if __name__ == "__main__":
    sys.exit(alias_main("baselines"))
