"""Throughput of SAC-KGRL on FetchPickAndPlace-v4 with the paper's networks (512x3, batch 2048).

Runs the real pipeline (``kgrl.experiments.runner.train``: CSV/TensorBoard logs, checkpoints with
the replay buffer, final evaluation) for ``learning_starts`` random steps plus a few hundred
training steps, times the training steps alone, and projects the wall-clock time of the paper's
1M-step protocol on this machine.

Usage::

    python -m benchmarks pickandplace_throughput run --train-steps 300

Writes ``bench-results/pickandplace_throughput.json``.
"""

from __future__ import annotations

import argparse
import time

import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from benchmarks.harness import alias_main, provenance, write_json
from kgrl.experiments import runner
from kgrl.experiments.config import resolve_config

ENV_ID = "FetchPickAndPlace-v4"
PAPER_STEPS = 1_000_000


class StepClock(BaseCallback):
    """Wall-clock time at which the run passes ``learning_starts`` and at its last step.

    :param learning_starts: steps of random actions before SAC starts its gradient steps.
    """

    def __init__(self, learning_starts: int):
        super().__init__()
        self.learning_starts = learning_starts
        self.start: tuple[int, float] | None = None
        self.end: tuple[int, float] | None = None

    def _on_step(self) -> bool:
        now = time.perf_counter()
        if self.start is None and self.num_timesteps >= self.learning_starts:
            self.start = (self.num_timesteps, now)
        self.end = (self.num_timesteps, now)
        return True


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--train-steps", type=int, default=300, help="steps after learning_starts")
    parser.add_argument("--learning-starts", type=int, default=None, help="override the preset's")
    parser.add_argument("--eval-episodes", type=int, default=10, help="evaluation episodes at the end")
    parser.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    parser.add_argument(
        "--buffer-size",
        type=int,
        default=100_000,
        help="replay buffer slots (paper: 1M; checkpoints hold only the filled part, and the per-step cost "
        "barely depends on it)",
    )
    parser.add_argument(
        "--inner-sac",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="train the inner policy as its own SAC actor too (default: the preset's, on)",
    )
    parser.add_argument("--run-dir", default="bench-results/pickandplace_run", help="run directory")
    parser.add_argument("--out", default="bench-results/pickandplace_throughput.json", help="JSON output")


def run(args: argparse.Namespace) -> int:
    th.set_num_threads(args.threads)

    overrides = {"eval_episodes": args.eval_episodes, "inner_sac": args.inner_sac}
    cfg = resolve_config(env=ENV_ID, algo="sac", overrides=overrides)
    if args.learning_starts is not None:
        cfg.algorithm.algo_kwargs["learning_starts"] = args.learning_starts
    cfg.algorithm.algo_kwargs["buffer_size"] = args.buffer_size
    starts = int(cfg.algorithm.algo_kwargs.get("learning_starts", 100))
    cfg.timesteps = starts + args.train_steps
    # The runner's checkpoints: the one at the start (as every run writes), then by time (the preset's
    # 10 minutes), each with the filled part of the replay buffer.
    cfg.checkpoints.checkpoint_freq = 0
    clock = StepClock(starts)

    wall = time.perf_counter()
    run_dir, result = runner.train(cfg, args.run_dir, progress_bar=False, overwrite=True, callbacks=[clock])
    wall = time.perf_counter() - wall
    assert clock.start is not None and clock.end is not None
    steps = clock.end[0] - clock.start[0]
    train_sps = steps / (clock.end[1] - clock.start[1])
    record = {
        "env": ENV_ID,
        "net_arch": cfg.head.policy_kwargs.get("net_arch"),
        "key_query_arch": cfg.head.policy_kwargs.get("key_query_arch"),
        "batch_size": cfg.algorithm.algo_kwargs.get("batch_size"),
        "buffer_size": args.buffer_size,
        "knowledge": cfg.knowledge,
        "inner_sac": cfg.extras.inner_sac,
        "learning_starts": starts,
        "train_steps_timed": steps,
        "train_steps_per_second": train_sps,
        "projected_hours_1M_steps": PAPER_STEPS / train_sps / 3600,
        "run_wall_seconds": wall,
        "torch_threads": args.threads,
        "run_dir": str(run_dir),
        "eval_success_rate": result.success_rate,
    }
    out = write_json(args.out, {**record, "run": provenance()})
    print(
        f"{ENV_ID} SAC-KGRL{' + inner_sac' if cfg.extras.inner_sac else ''} {record['net_arch']} "
        f"batch {record['batch_size']}: "
        f"{train_sps:.2f} training steps/s over {steps} steps -> "
        f"{record['projected_hours_1M_steps']:.1f} h for 1M steps (run dir {run_dir}, written {out})"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(alias_main("pickandplace_throughput"))
