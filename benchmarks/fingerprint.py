"""Fingerprints of short trainings, one per method: compare two commits on one machine.

Each case trains through ``kgrl train`` (a fresh process, so nothing is shared between cases), then
hashes what the run wrote: every tensor of ``model.zip``, the whole ``eval.json`` and the
non-timing columns of ``progress.csv``. A refactor that keeps behaviour keeps every hash. Hashes are
comparable only on one machine: torch's kernels round differently on other CPUs.

    python -m benchmarks fingerprint run --out before.json          # on the old commit
    python -m benchmarks fingerprint run --out after.json --compare before.json

(``python -m benchmarks.fingerprint --out ... --compare ...`` is the same command.)
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from benchmarks.harness import alias_main

MINIGRID = ["--env", "MiniGrid-DoorKey-5x5-v0", "--timesteps", "4096", "--eval-episodes", "5"]
REACH = ["--env", "FetchReach-v4", "--timesteps", "1300", "--eval-episodes", "2"]
CASES: dict[str, list[str]] = {
    "ppo-kgrl": [*MINIGRID, "--algo", "ppo", "--method", "kgrl"],
    "ppo-kgrl-dummy": [*MINIGRID, "--algo", "ppo", "--method", "kgrl", "--vec-env", "dummy"],
    "a2c-kgrl": [*MINIGRID, "--algo", "a2c", "--method", "kgrl"],
    "ppo-rl": [*MINIGRID, "--algo", "ppo", "--method", "rl"],
    "ppo-bc": [*MINIGRID, "--algo", "ppo", "--method", "bc"],
    "ppo-rl+bc": [*MINIGRID, "--algo", "ppo", "--method", "rl+bc"],
    "a2c-rl+bc": [*MINIGRID, "--algo", "a2c", "--method", "rl+bc"],
    "ppo-a2t": [*MINIGRID, "--algo", "ppo", "--method", "a2t"],
    "ppo-kogun": [*MINIGRID, "--algo", "ppo", "--method", "kogun"],
    "sac-kgrl-inner-handover": [*REACH, "--algo", "sac", "--method", "kgrl"],
    "sac-kgrl-paper": [*REACH, "--algo", "sac", "--method", "kgrl", "--no-inner-sac"],
    "sac-rl": [*REACH, "--algo", "sac", "--method", "rl"],
    "sac-rl+bc": [*REACH, "--algo", "sac", "--method", "rl+bc", "--demo-steps", "300"],
}
TIMING = ("time/", "fps")


def _digest(run_dir: Path) -> dict[str, str]:
    from stable_baselines3.common.save_util import load_from_zip_file

    out: dict[str, str] = {}
    _, params, _ = load_from_zip_file(run_dir / "model.zip", device="cpu", load_data=False)
    h = hashlib.sha256()
    for group in sorted(params or {}):
        for key, value in sorted(params[group].items()):
            if hasattr(value, "numpy"):
                h.update(key.encode())
                h.update(value.detach().cpu().numpy().tobytes())
    out["params"] = h.hexdigest()[:16]
    evaluation = json.loads((run_dir / "eval.json").read_text())  # returns, and what they were scored with
    out["eval"] = hashlib.sha256(json.dumps(evaluation, sort_keys=True).encode()).hexdigest()[:16]
    progress = run_dir / "progress.csv"
    if progress.is_file() and progress.stat().st_size:
        with progress.open() as f:
            rows = [{k: v for k, v in r.items() if not any(t in k for t in TIMING)} for r in csv.DictReader(f)]
        out["progress"] = hashlib.sha256(json.dumps(rows, sort_keys=True).encode()).hexdigest()[:16]
    return out


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="JSON file of the hashes")
    p.add_argument("--compare", default=None, help="an earlier --out: report each case that differs")
    p.add_argument("--only", default=None, help="only the cases whose name contains this")
    p.add_argument("--keep", default=None, help="keep the run directories here (default: a temporary directory)")


def run(args: argparse.Namespace) -> int:
    cases = {k: v for k, v in CASES.items() if not args.only or args.only in k}
    result: dict[str, dict[str, str]] = {}
    with tempfile.TemporaryDirectory() as tmp_dir:
        tmp = args.keep or tmp_dir
        for i, (name, flags) in enumerate(cases.items(), 1):
            run_dir = Path(tmp) / name
            cmd = [sys.executable, "-m", "kgrl.cli", "train", *flags, "--out", str(run_dir), "--no-progress"]
            done = subprocess.run(cmd, capture_output=True, text=True)
            if done.returncode != 0:
                result[name] = {"error": done.stderr.strip().splitlines()[-1] if done.stderr else "failed"}
            else:
                result[name] = _digest(run_dir)
            print(f"[{i}/{len(cases)}] {name}: {result[name]}", flush=True)
    Path(args.out).write_text(json.dumps(result, indent=2))
    if args.compare:
        before = json.loads(Path(args.compare).read_text())
        differ = [n for n in result if before.get(n) != result[n]]
        print("same as", args.compare, "in every case" if not differ else f"except: {', '.join(differ)}")
        return 1 if differ else 0
    return 0


if __name__ == "__main__":
    raise SystemExit(alias_main("fingerprint"))
