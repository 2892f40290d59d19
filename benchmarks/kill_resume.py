"""Kill ``kgrl train`` with SIGKILL at random moments, resume it, and compare with an uninterrupted run.

``python benchmarks/kill_resume.py --trials 10`` (from the repository root): one uninterrupted run, then
``--trials`` runs of the same settings, each killed at a random row of its log (after its first
checkpoint) and resumed with ``kgrl train --resume``. A trial passes when the resumed run ends at the
requested frame count with one log row per rollout (none doubled, none missing) and the same curve
(every column but the wall-clock ones) and evaluation as the uninterrupted run. ``tests/test_resume.py``
runs two trials of this; here as many as you like.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd
import yaml

from kgrl.experiments.checkpoints import list_checkpoints

ENV = "MiniGrid-Empty-5x5-v0"
N_ENVS, N_STEPS = 4, 64  # a rollout, and a log row, every 256 frames
SMALL = {"algo_kwargs": {"n_steps": N_STEPS}}


def train_flags(timesteps: int) -> list[str]:
    return [
        "--env", ENV, "--n-envs", str(N_ENVS), "--timesteps", str(timesteps), "--checkpoint-freq", "512",
        "--eval-episodes", "4", "--config", "small.yml", "--no-progress",
    ]  # fmt: skip


def curve(run: Path) -> pd.DataFrame:
    """The log without its wall-clock columns (time/fps, time/time_elapsed and the per-session
    time/iterations, which SB3 counts from each learn call), columns sorted (SB3 orders new columns
    as a set difference, so by string hash, which differs between processes)."""
    log = pd.read_csv(run / "progress.csv")
    return log[sorted(c for c in log.columns if not c.startswith("time/"))]


def kgrl_cli(*args: str, cwd: Path) -> subprocess.Popen:
    """``kgrl ARGS`` in a fresh interpreter, in ``cwd``."""
    return subprocess.Popen(
        [sys.executable, "-m", "kgrl.cli", *args],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONWARNINGS": "ignore"},
    )


def eval_returns(run: Path) -> list[float]:
    return json.loads((run / "eval.json").read_text())["returns"]


def log_rows(run: Path) -> int:
    try:
        return max(len((run / "progress.csv").read_text().splitlines()) - 1, 0)
    except OSError:
        return 0


def stop_at_random_row(proc: subprocess.Popen, run: Path, sig: int, rng: random.Random, rows: int) -> int:
    """Send ``sig`` to ``proc`` once its log has a random number of rows (and it wrote a checkpoint):
    a moment inside training on a fast machine as on a slow one. Returns the row it waited for."""
    target = rng.randint(2, rows - 4)
    deadline = time.monotonic() + 240
    while log_rows(run) < target or not list_checkpoints(run):
        if proc.poll() is not None:
            raise RuntimeError(f"the run ended before row {target}: {proc.communicate()}")
        if time.monotonic() > deadline:
            raise RuntimeError("the run made no progress in 4 minutes")
        time.sleep(0.002)
    time.sleep(rng.uniform(0, 0.05))
    proc.send_signal(sig)
    return target


def uninterrupted(root: Path, timesteps: int) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    (root / "small.yml").write_text(yaml.safe_dump(SMALL))
    proc = kgrl_cli("train", *train_flags(timesteps), "--out", "run", cwd=root)
    _, err = proc.communicate(timeout=600)
    if proc.returncode != 0:
        raise RuntimeError(err)
    return root / "run"


def trial(root: Path, reference: Path, timesteps: int, rng: random.Random) -> dict:
    """One kill and resume; returns what was compared."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "small.yml").write_text(yaml.safe_dump(SMALL))
    run = root / "run"
    rows = timesteps // (N_ENVS * N_STEPS)
    proc = kgrl_cli("train", *train_flags(timesteps), "--out", "run", cwd=root)
    row = stop_at_random_row(proc, run, signal.SIGKILL, rng, rows)
    proc.communicate(timeout=60)
    resumed_from = list_checkpoints(run)[-1].frames
    again = kgrl_cli("train", "--resume", "run", "--no-progress", cwd=root)
    _, err = again.communicate(timeout=600)
    frames = json.loads((run / "train.json").read_text())["timesteps"] if again.returncode == 0 else None
    steps = pd.read_csv(run / "progress.csv")["time/total_timesteps"].tolist() if again.returncode == 0 else []
    same_curve = again.returncode == 0 and curve(run).equals(curve(reference))
    same_eval = again.returncode == 0 and eval_returns(run) == eval_returns(reference)
    return {
        "killed_at_row": row,
        "killed_rc": proc.returncode,
        "resumed_from_frame": resumed_from,
        "resume_rc": again.returncode,
        "resume_error": err.strip().splitlines()[-1] if again.returncode else "",
        "frames": frames,
        "rows_continuous": steps == [N_ENVS * N_STEPS * (i + 1) for i in range(rows)],
        "same_curve": bool(same_curve),
        "same_eval": bool(same_eval),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python benchmarks/kill_resume.py", description=__doc__)
    p.add_argument("--trials", type=int, default=10, help="kills at random moments")
    p.add_argument("--timesteps", type=int, default=8192, help="frames of each run")
    p.add_argument("--seed", type=int, default=None, help="seed of the random kill moments (default: random)")
    p.add_argument("--out", default=None, help="JSON output path")
    args = p.parse_args(argv)
    rng = random.Random(args.seed)
    with tempfile.TemporaryDirectory() as tmp:
        reference = uninterrupted(Path(tmp) / "reference", args.timesteps)
        results = []
        for i in range(args.trials):
            r = trial(Path(tmp) / f"trial{i}", reference, args.timesteps, rng)
            ok = r["resume_rc"] == 0 and r["frames"] == args.timesteps and r["rows_continuous"] and r["same_curve"]
            r["pass"] = bool(ok and r["same_eval"])
            results.append(r)
            print(
                f"trial {i}: killed at row {r['killed_at_row']} (rc {r['killed_rc']}), resumed from frame "
                f"{r['resumed_from_frame']}: frames {r['frames']}, continuous log {r['rows_continuous']}, same curve "
                f"{r['same_curve']}, same evaluation {r['same_eval']} -> {'pass' if r['pass'] else 'FAIL'}",
                flush=True,
            )
    passed = sum(r["pass"] for r in results)
    print(f"{passed} passed, {len(results) - passed} failed")
    if args.out:
        Path(args.out).write_text(json.dumps({"timesteps": args.timesteps, "trials": results}, indent=2))
    return 0 if passed == len(results) else 1


if __name__ == "__main__":
    sys.exit(main())
