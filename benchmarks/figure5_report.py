"""Table and plot of the Figure 5 runs written by ``benchmarks/figure5_reuse.sh``.

``python benchmarks/figure5_report.py OUT_DIR [--json PATH] [--png PATH]``: reads the sample-efficiency
logs (``kgrl_all.jsonl``, ``ppo.jsonl``, ``reuse_goal.jsonl``, ``reuse_reuse.jsonl``) in ``OUT_DIR``, prints
the frames each seed needed to reach a confirmed mean return of 0.9 on DoorKey-8x8 and their median, and
plots every evaluation (mean return against frames, one line per seed, one colour per method).
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path
from typing import Any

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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python benchmarks/figure5_report.py", description=__doc__)
    p.add_argument("out_dir", type=Path, help="the directory figure5_reuse.sh wrote")
    p.add_argument("--threshold", type=float, default=0.9)
    p.add_argument("--cap", type=int, default=1_000_000, help="the runs' frame cap")
    p.add_argument("--json", type=Path, default=None, help="write the table and every evaluation here")
    p.add_argument("--png", type=Path, default=None, help="write the plot here")
    args = p.parse_args(argv)
    runs = read(args.out_dir)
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
        args.json.write_text(json.dumps({"table": rows, "runs": runs}, indent=1))
    if args.png:
        print(f"wrote {plot(runs, args.png, args.threshold)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
