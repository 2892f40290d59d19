"""Kill ``kgrl train`` with SIGKILL at random moments, resume it, and compare with an uninterrupted run.

``python -m benchmarks kill_resume run --trials 10`` (from the repository root): one uninterrupted run, then
``--trials`` runs of the same settings, each killed at a random row of its log (after its first
checkpoint) and resumed with ``kgrl train --resume``. A trial passes when the resumed run ends at the
requested frame count with one log row per rollout (none doubled, none missing) and the same curve
(every column but the wall-clock ones) and evaluation as the uninterrupted run. The kill moments come
from ``--seed`` (printed when not given), so a failing trial can be replayed. ``tests/integration/test_resume.py``
runs two trials of this with the same code (``tests/helpers.py``); here as many as you like.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

if not __package__:  # run as a file (python benchmarks/kill_resume.py): the harness lives in tests/helpers.py
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.harness import alias_main, provenance, write_json
from kgrl.budget import cap_frames
from tests.helpers import trial, uninterrupted


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--trials", type=int, default=10, help="kills at random moments")
    p.add_argument("--timesteps", type=int, default=8192, help="frames of each run (KGRL_MAX_FRAMES caps it)")
    p.add_argument("--seed", type=int, default=None, help="seed of the random kill moments (default: a fresh one)")
    p.add_argument("--out", default="bench-results/kill_resume.json", help="JSON output path (default %(default)s)")


def run(args: argparse.Namespace) -> int:
    args.timesteps = cap_frames(args.timesteps)  # the runs kgrl train starts are capped the same way
    seed = int(np.random.SeedSequence().entropy % 2**32) if args.seed is None else args.seed
    print(f"kill moments from --seed {seed}", flush=True)
    rng = np.random.default_rng(seed)
    with tempfile.TemporaryDirectory() as tmp:
        reference = uninterrupted(Path(tmp) / "reference", args.timesteps)
        results = []
        for i in range(args.trials):
            r = trial(Path(tmp) / f"trial{i}", reference, args.timesteps, rng)
            ok = r["resume_rc"] == 0 and r["frames"] == args.timesteps and r["rows_continuous"] and r["same_curve"]
            r["pass"] = bool(ok and r["same_eval"])
            results.append(r)
            print(
                f"trial {i}: killed {r['kill_delay_s']} s after row {r['killed_at_row']} (rc {r['killed_rc']}), "
                f"resumed from frame {r['resumed_from_frame']}: frames {r['frames']}, continuous log "
                f"{r['rows_continuous']}, same curve {r['same_curve']}, same evaluation {r['same_eval']} -> "
                f"{'pass' if r['pass'] else 'FAIL'}",
                flush=True,
            )
    passed = sum(r["pass"] for r in results)
    print(f"{passed} passed, {len(results) - passed} failed (--seed {seed})")
    write_json(args.out, {"timesteps": args.timesteps, "seed": seed, "trials": results, "run": provenance()})
    return 0 if passed == len(results) else 1


if __name__ == "__main__":
    sys.exit(alias_main("kill_resume"))
