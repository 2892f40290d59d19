"""Paper Figure 5 on DoorKey-8x8: agents trained on other tasks, reused, against PPO and PPO-KGRL(all).

``python -m benchmarks figure5 run [--out DIR] [--seeds 3] [--max-frames 1000000] [--workers 2]``, each step a
cell that is skipped once finished (so an interrupted run goes on where it stopped):

1. trains the agents to reuse with ``kgrl train`` (Unlock with get_key + open_door, Empty-Random-5x5 with
   go_to_goal, the presets' frames unless ``--reuse-frames``) and exports them with ``kgrl knowledge export``;
2. runs the ``sample_efficiency`` benchmark on DoorKey-8x8 for PPO-KGRL(all), PPO, Unlock (reused) +
   go_to_goal and Unlock (reused) + Empty-Random (reused), ``--workers`` of them at a time.

``python -m benchmarks figure5 report [--out DIR] [--json PATH] [--png PATH]``: reads the sample-efficiency
logs (``kgrl_all.jsonl``, ``ppo.jsonl``, ``reuse_goal.jsonl``, ``reuse_reuse.jsonl``) in ``DIR``, prints
the frames each seed needed to reach a confirmed mean return of 0.9 on DoorKey-8x8 and their median, and
plots every evaluation (mean return against frames, one line per seed, one colour per method).
KGRL_MAX_FRAMES caps every training, as it caps ``kgrl train``.
"""

from __future__ import annotations

import argparse
import json
import shlex
import statistics
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from pathlib import Path
from typing import Any

from benchmarks.harness import Cell, alias_main, provenance, run_cells, write_json
from kgrl.experiments.run_dir import RunDir

OUT = Path("bench-results/figure5")
ENV = "MiniGrid-DoorKey-8x8-v0"
UNLOCK, EMPTY = "MiniGrid-Unlock-v0", "MiniGrid-Empty-Random-5x5-v0"

RUNS = {
    "kgrl_all": "PPO-KGRL (get_key, open_door, go_to_goal)",
    "ppo": "PPO",
    "reuse_goal": "Unlock (reused) + go_to_goal",
    "reuse_reuse": "Unlock (reused) + Empty-Random (reused)",
}


def read(out: Path) -> dict[str, dict[int, list[dict[str, Any]]]]:
    """``{run: {seed: [evaluation, ...]}}`` from the JSON-lines logs."""
    runs: dict[str, dict[int, list[dict[str, Any]]]] = {}
    for key in RUNS:
        path = out / f"{key}.jsonl"
        if not path.is_file():
            continue
        for line in path.read_text().splitlines():
            event = json.loads(line)
            if "seed" in event:
                runs.setdefault(key, {}).setdefault(int(event["seed"]), []).append(event)
    return runs


def frames_to_threshold(events: list[dict[str, Any]], threshold: float) -> int | None:
    hit = [e["frames"] for e in events if e.get("confirm_return") is not None and e["confirm_return"] >= threshold]
    return hit[0] if hit else None


def table(runs: dict[str, dict[int, list[dict[str, Any]]]], threshold: float, cap: int) -> list[dict[str, Any]]:
    rows = []
    for key, seeds in runs.items():
        per_seed = {s: frames_to_threshold(ev, threshold) for s, ev in sorted(seeds.items())}
        values = sorted(float("inf") if f is None else f for f in per_seed.values())
        median = statistics.median(values)
        rows.append(
            {
                "method": RUNS[key],
                "per_seed": per_seed,
                "last": {s: (ev[-1]["frames"], ev[-1]["mean_return"]) for s, ev in sorted(seeds.items())},
                "median": None if median == float("inf") else int(median),
                "cap": cap,
            }
        )
    return rows


def plot(runs: dict[str, dict[int, list[dict[str, Any]]]], path: Path, threshold: float) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4))
    for i, (key, seeds) in enumerate(runs.items()):
        for j, (_, events) in enumerate(sorted(seeds.items())):
            ax.plot(
                [e["frames"] for e in events],
                [e["mean_return"] for e in events],
                color=f"C{i}",
                alpha=0.8,
                label=RUNS[key] if j == 0 else None,
            )
    ax.axhline(threshold, color="0.5", linestyle=":", linewidth=1)
    ax.set_xlabel("training frames")
    ax.set_ylabel("mean return (30 sampled episodes)")
    ax.set_title("DoorKey-8x8: reuse of earlier agents (paper Figure 5), one line per seed", fontsize="medium")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small", loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=OUT, help="where every cell goes (default %(default)s)")
    p.add_argument("--seeds", type=int, default=3, help="seeds of each DoorKey-8x8 method (default 3)")
    p.add_argument(
        "--max-frames", type=int, default=1_000_000, help="frame cap of each DoorKey-8x8 run (KGRL_MAX_FRAMES caps it)"
    )
    p.add_argument("--reuse-frames", type=int, default=None, help="frames of the reused agents (default: presets')")
    p.add_argument("--eval-every", type=int, default=50_000, help="evaluate every N frames (default %(default)s)")
    p.add_argument("--eval-episodes", type=int, default=30, help="episodes per evaluation (default %(default)s)")
    p.add_argument("--confirm-episodes", type=int, default=100, help="episodes to confirm 0.9 (default %(default)s)")
    p.add_argument("--workers", type=int, default=2, help="DoorKey-8x8 methods trained at a time (default 2)")


def _logged(cmd: list[str], log: Path) -> None:
    """Run ``cmd`` with its output in ``log``; a failure names the log."""
    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("w") as f:
        done = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT)
    if done.returncode != 0:
        raise SystemExit(f"`{shlex.join(cmd)}` failed (exit status {done.returncode}); its output is in {log}")


def _reused(out: Path, name: str, env: str, frames: int | None) -> list[Cell]:
    """Train the agent to reuse on ``env`` and export it as ``OUT/NAME.kgrl``: two cells."""
    run_dir, kgrl = out / name, [sys.executable, "-m", "kgrl.cli"]
    budget = [] if frames is None else ["--timesteps", str(frames)]
    train = [*kgrl, "train", "--env", env, "--out", str(run_dir), "--no-progress", "--overwrite", *budget]
    export = [*kgrl, "knowledge", "export", str(run_dir), "--name", name, "--out", str(out / f"{name}.kgrl")]
    return [
        Cell(f"train {name}", run_dir, partial(_logged, train, out / f"{name}.log"), lambda d: RunDir(d).is_finished()),
        Cell(f"export {name}", out / f"{name}.kgrl", partial(_logged, export, out / f"{name}_export.log")),
    ]


def _doorkey(out: Path, key: str, flags: list[str], args: argparse.Namespace) -> Cell:
    """One DoorKey-8x8 method, all its seeds: the ``sample_efficiency`` benchmark, its log ``OUT/KEY.jsonl``."""
    results = out / "cells" / key

    def make() -> None:
        (out / f"{key}.jsonl").unlink(missing_ok=True)  # an interrupted run's events: it starts again
        cmd = [sys.executable, "-m", "benchmarks", "sample_efficiency", "run", "--results-dir", str(results)]
        cmd += ["--envs", ENV, "--seeds", str(args.seeds), "--max-frames", str(args.max_frames)]
        cmd += ["--eval-every", str(args.eval_every), "--eval-episodes", str(args.eval_episodes)]
        cmd += ["--confirm-episodes", str(args.confirm_episodes), *flags, "--log", str(out / f"{key}.jsonl")]
        _logged(cmd, out / f"{key}.log")

    return Cell(f"{RUNS[key]} on DoorKey-8x8", results, make, lambda d: any(d.glob("sample-efficiency-*.json")))


def run(args: argparse.Namespace) -> int:
    out = args.out
    run_cells(
        [*_reused(out, "unlock", UNLOCK, args.reuse_frames), *_reused(out, "empty_random", EMPTY, args.reuse_frames)]
    )
    unlock, empty = str(out / "unlock.kgrl"), str(out / "empty_random.kgrl")
    chains = [  # the reuse runs in one chain, the baselines in the other, as the two run side by side
        [
            _doorkey(out, "reuse_goal", ["--methods", "kgrl", "--knowledge", unlock, "go_to_goal"], args),
            _doorkey(out, "reuse_reuse", ["--methods", "kgrl", "--knowledge", unlock, empty], args),
        ],
        [_doorkey(out, "kgrl_all", ["--methods", "kgrl"], args), _doorkey(out, "ppo", ["--methods", "rl"], args)],
    ]
    if args.workers <= 1:
        chains = [[cell for chain in chains for cell in chain]]
    with ThreadPoolExecutor(max_workers=len(chains)) as pool:  # each cell is a process of its own
        list(pool.map(run_cells, chains))
    print(f"done: {out}; `python -m benchmarks figure5 report --out {out}` writes the table")
    return 0


def add_report_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=OUT, help="the folder run wrote (default %(default)s)")
    p.add_argument("--threshold", type=float, default=0.9)
    p.add_argument("--cap", type=int, default=1_000_000, help="the runs' frame cap")
    p.add_argument("--json", type=Path, default=None, help="write the table and every evaluation here")
    p.add_argument("--png", type=Path, default=None, help="write the plot here")


def report(args: argparse.Namespace) -> int:
    runs = read(args.out)
    if not runs:
        raise SystemExit(f"no sample-efficiency logs in {args.out}; `python -m benchmarks figure5 run` writes them")
    rows = table(runs, args.threshold, args.cap)
    print(f"| method | {' | '.join(f'seed {s}' for s in range(3))} | median |")
    print("|---|---|---|---|---|")
    for r in rows:
        cells = []
        for s, f in r["per_seed"].items():
            frames, ret = r["last"][s]
            missed = f"not within {args.cap:,} (mean return {ret:.3f} at {frames:,})"
            cells.append(f"{f:,}" if f is not None else missed)
        median = f"{r['median']:,}" if r["median"] is not None else f"> {args.cap:,}"
        print(f"| {r['method']} | {' | '.join(cells)} | **{median}** |")
    if args.json:
        write_json(args.json, {"table": rows, "runs": runs, "report": provenance()})
    if args.png:
        print(f"wrote {plot(runs, args.png, args.threshold)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(alias_main("figure5"))
