"""Helpers shared by test modules and the benchmarks (fixtures live in conftest.py).

The benchmarks import from here, the tests never from ``benchmarks/``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from kgrl.experiments.checkpoints import list_checkpoints
from kgrl.reproduce.sweep import worker_context


def learn_until(
    model: Any, score: Callable[[], float], threshold: float, *, budget: int, every: int
) -> tuple[int | None, list[float]]:
    """Train ``model`` in chunks of ``every`` frames until ``score() >= threshold`` or ``budget`` is spent.

    Tianshou's ``stop_fn``, for any SB3 algorithm: learning tests claim that a threshold is reached
    within a budget with margin, not one seed's exact outcome (which differs between CPU models).

    :return: the frames trained when the threshold was first reached (None if never), and every score.
    """
    scores: list[float] = []
    while model.num_timesteps < budget:
        model.learn(every, reset_num_timesteps=False)
        scores.append(score())
        if scores[-1] >= threshold:
            return int(model.num_timesteps), scores
    return None, scores


# --------------------------------------------------------------------------------------------------
# Kill and resume: `kgrl train` in a real subprocess, stopped by a real signal at a random row of its log
# (tests/integration/test_resume.py, and benchmarks/kill_resume.py for as many trials as asked)
# --------------------------------------------------------------------------------------------------
KILL_ENV = "MiniGrid-Empty-5x5-v0"
N_ENVS, N_STEPS = 4, 64  # a rollout, and a log row, every 256 frames
SMALL = {"algo_kwargs": {"n_steps": N_STEPS}}
KILL_SEED_VAR = "KGRL_TEST_KILL_SEED"


def kill_seed(test_id: str) -> int:
    """The seed of a test's kill moments: ``$KGRL_TEST_KILL_SEED`` when set (to replay a failure), else
    one fixed per test, derived from its id, so that every run of the suite kills at the same rows."""
    given = os.environ.get(KILL_SEED_VAR)
    return int(given) if given else zlib.crc32(test_id.encode())


def train_flags(timesteps: int) -> list[str]:
    return [
        "--env", KILL_ENV, "--n-envs", str(N_ENVS), "--timesteps", str(timesteps), "--checkpoint-freq", "512",
        "--eval-episodes", "4", "--config", "small.yml", "--no-progress",
    ]  # fmt: skip


def curve(run: Path) -> pd.DataFrame:
    """The log without its wall-clock columns (time/fps, time/time_elapsed and the per-session
    time/iterations, which SB3 counts from each learn call), columns sorted (SB3 orders new columns
    as a set difference, so by string hash, which differs between processes)."""
    log = pd.read_csv(run / "progress.csv")
    return log[sorted(c for c in log.columns if not c.startswith("time/"))]


def user_knowledge_env(**extra: str) -> dict[str, str]:
    """The environment of a fresh ``kgrl`` interpreter that imports ``tests.user_knowledge`` from any
    directory (this checkout's root on its path), warnings off, with ``extra`` set."""
    root = str(Path(__file__).resolve().parents[1])
    path = os.pathsep.join(p for p in (os.environ.get("PYTHONPATH", ""), root) if p)
    return {**os.environ, "PYTHONPATH": path, "PYTHONWARNINGS": "ignore", **extra}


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


def stop_at_random_row(
    proc: subprocess.Popen, run: Path, sig: int, rng: np.random.Generator, rows: int
) -> tuple[int, float]:
    """Send ``sig`` to ``proc`` a random delay after its log has a random number of rows (and it wrote a
    checkpoint): a moment inside training on a fast machine as on a slow one.

    :return: the kill moment: the row it waited for and the delay after it, in seconds.
    """
    target = int(rng.integers(2, rows - 4, endpoint=True))
    delay = float(rng.uniform(0, 0.05))
    deadline = time.monotonic() + 240
    while log_rows(run) < target or not list_checkpoints(run):
        if proc.poll() is not None:
            raise RuntimeError(f"the run ended before row {target}: {proc.communicate()}")
        if time.monotonic() > deadline:
            raise RuntimeError("the run made no progress in 4 minutes")
        time.sleep(0.002)
    time.sleep(delay)
    proc.send_signal(sig)
    return target, delay


def uninterrupted(root: Path, timesteps: int) -> Path:
    """A run of the kill trials' settings that nothing stops, in ``root/run``."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "small.yml").write_text(yaml.safe_dump(SMALL))
    proc = kgrl_cli("train", *train_flags(timesteps), "--out", "run", cwd=root)
    _, err = proc.communicate(timeout=600)
    if proc.returncode != 0:
        raise RuntimeError(err)
    return root / "run"


def trial(root: Path, reference: Path, timesteps: int, rng: np.random.Generator) -> dict[str, Any]:
    """One SIGKILL at a random moment and a resume; returns the kill moment and what was compared."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "small.yml").write_text(yaml.safe_dump(SMALL))
    run = root / "run"
    rows = timesteps // (N_ENVS * N_STEPS)
    proc = kgrl_cli("train", *train_flags(timesteps), "--out", "run", cwd=root)
    row, delay = stop_at_random_row(proc, run, signal.SIGKILL, rng, rows)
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
        "kill_delay_s": round(delay, 4),
        "killed_rc": proc.returncode,
        "resumed_from_frame": resumed_from,
        "resume_rc": again.returncode,
        "resume_error": err.strip().splitlines()[-1] if again.returncode else "",
        "frames": frames,
        "rows_continuous": steps == [N_ENVS * N_STEPS * (i + 1) for i in range(rows)],
        "same_curve": bool(same_curve),
        "same_eval": bool(same_eval),
    }


def _run_forked(module: str, args: tuple[str, ...], cwd: str, env: dict[str, str], out: str, err: str) -> None:
    """In the forked process: what ``python -m MODULE ARGS`` in ``cwd`` with ``env`` does, output to files."""
    import multiprocessing
    import runpy
    import warnings

    # multiprocessing made this process's default start method the fork server's; a fresh interpreter has
    # the platform's (code that starts processes of its own, as the authors' ParallelEnv, relies on it).
    multiprocessing.set_start_method(None, force=True)
    os.chdir(cwd)
    os.environ.clear()
    os.environ.update(env)
    if env.get("PYTHONWARNINGS") == "ignore":
        warnings.simplefilter("ignore")
    for fd, path in ((1, out), (2, err)):
        target = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(target, fd)
        os.close(target)
    sys.path.insert(0, cwd)  # as `python -m` puts the working directory first
    sys.argv = [module, *args]
    try:
        runpy.run_module(module, run_name="__main__", alter_sys=True)
    finally:
        sys.stdout.flush()
        sys.stderr.flush()


def run_module(
    module: str, *args: str, cwd: Path, env: dict[str, str] | None = None, timeout: float = 600
) -> subprocess.CompletedProcess:
    """``python -m MODULE ARGS``, run in a process forked from a server that has imported torch, SB3 and kgrl
    once (Linux; elsewhere a fresh interpreter). The process is a new one all the same: its own working
    directory, environment, ``sys.argv`` and exit code; the module itself (a benchmark) is imported anew in it.
    It saves each command the seconds of those imports, as kgrl's sweep workers do."""
    import tempfile

    env = dict(os.environ if env is None else env)
    context = worker_context()  # kgrl's sweep workers' way to start, preloaded with the training stack
    if context.get_start_method() != "forkserver":
        return subprocess.run(
            [sys.executable, "-m", module, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
        )
    with tempfile.TemporaryDirectory() as tmp:
        out, err = Path(tmp, "stdout"), Path(tmp, "stderr")
        proc = context.Process(target=_run_forked, args=(module, args, str(cwd), env, str(out), str(err)))
        proc.start()
        proc.join(timeout)
        if proc.exitcode is None:
            proc.kill()
            proc.join()
            raise subprocess.TimeoutExpired([module, *args], timeout)
        return subprocess.CompletedProcess(
            [module, *args], proc.exitcode, out.read_text(errors="replace"), err.read_text(errors="replace")
        )
