"""One writer per run directory, and readers that read only what is written whole.

A trainer in a real subprocess is held mid-training (its knowledge waits for a file the test writes),
so the second writer meets a lock that is certainly held, on a fast machine as on a slow one.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
import yaml

from kgrl.cli import main
from kgrl.experiments.checkpoints import list_checkpoints
from kgrl.experiments.run_dir import RunDir
from tests.helpers import user_knowledge_env

TIMESTEPS, ROLLOUT = 512, 128  # 2 envs x 64 steps: four rollouts, four log rows


def _flags(out: str) -> list[str]:
    return [
        "train", "--env", "CartPole-v1", "--knowledge", "tests.user_knowledge:lean_until_released", "--n-envs", "2",
        "--timesteps", str(TIMESTEPS), "--checkpoint-freq", str(ROLLOUT), "--eval-episodes", "2", "--config",
        "small.yml", "--no-progress", "--out", out,
    ]  # fmt: skip


def _held_trainer(root: Path) -> tuple[subprocess.Popen, Path]:
    """``kgrl train`` in a subprocess, held in its rollout after its checkpoint at frame ``ROLLOUT`` (its
    second) until ``root/release`` exists."""
    (root / "small.yml").write_text(yaml.safe_dump({"algo_kwargs": {"n_steps": 64, "batch_size": 64}}))
    run = root / "run"
    env = user_knowledge_env(
        KGRL_TEST_HOLD_AFTER=str(run / "checkpoints" / f"ckpt-{ROLLOUT:012d}"), KGRL_TEST_RELEASE=str(root / "release")
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "kgrl.cli", *_flags("run")],
        cwd=root,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 120
    while ROLLOUT not in [c.frames for c in list_checkpoints(run)]:
        if proc.poll() is not None:
            raise RuntimeError(f"the trainer ended before its checkpoint at frame {ROLLOUT}: {proc.communicate()}")
        if time.monotonic() > deadline:
            raise RuntimeError("the trainer wrote no checkpoint in 2 minutes")
        time.sleep(0.02)
    return proc, run


# Each of these two runs a real `kgrl train` subprocess (about 15 s of CPU, most of it the interpreter's start
# and the imports), as the kill tests of test_resume.py do: expensive, like them.
@pytest.mark.expensive
def test_a_second_trainer_is_refused_with_one_line_and_the_first_finishes_intact(tmp_path, monkeypatch, capsys):
    first, run = _held_trainer(tmp_path)
    try:
        monkeypatch.chdir(tmp_path)
        config = (run / "config.yaml").read_bytes()
        assert main(_flags("run")) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1, err
        assert f"is being written by another process (pid {first.pid}: kgrl train --env CartPole-v1" in err
        assert main(["train", "--resume", "run", "--no-progress"]) == 2  # a resume too, and a sweep's task
        assert f"(pid {first.pid}: kgrl train" in capsys.readouterr().err
        assert main(["eval", "run"]) == 2  # a reader: the run is unfinished
        err = capsys.readouterr().err
        assert "is unfinished" in err and "--checkpoint latest" in err and err.count("\n") == 1
        assert main(["eval", "run", "--checkpoint", "latest", "--episodes", "2"]) == 0
        out = capsys.readouterr().out
        assert f"run run is unfinished: evaluating its checkpoint at frame {ROLLOUT} (ckpt-" in out
    finally:
        (tmp_path / "release").touch()
    _, err = first.communicate(timeout=300)
    assert first.returncode == 0, err
    assert (run / "config.yaml").read_bytes() == config and RunDir(run).is_finished()
    steps = pd.read_csv(run / "progress.csv")["time/total_timesteps"].tolist()
    assert steps == [ROLLOUT * (i + 1) for i in range(TIMESTEPS // ROLLOUT)]
    assert json.loads((run / "train.json").read_text())["timesteps"] == TIMESTEPS
    assert (run / "kgrl.lock").read_text() == ""  # released: the holder's name went with it


@pytest.mark.expensive
def test_a_sigkilled_trainers_lock_does_not_block_resume(tmp_path, monkeypatch, capsys):
    first, run = _held_trainer(tmp_path)
    first.send_signal(signal.SIGKILL)
    first.communicate(timeout=60)
    assert f'"pid": {first.pid}' in (run / "kgrl.lock").read_text()  # its file stays; the kernel dropped the lock
    monkeypatch.chdir(tmp_path)
    assert main(["train", "--resume", "run", "--no-progress"]) == 0
    assert "is being written" not in capsys.readouterr().err
    assert RunDir(run).is_finished() and json.loads((run / "train.json").read_text())["resumed_from"] == ROLLOUT


@pytest.mark.parametrize("command", ["eval", "explain"])
def test_readers_of_a_run_without_checkpoints_say_so(tmp_path, capsys, command):
    from kgrl.experiments.config import resolve_config

    RunDir(tmp_path / "run").start(resolve_config("CartPole-v1", overrides={"method": "rl"}))
    assert main([command, str(tmp_path / "run")]) == 2
    assert "is unfinished" in capsys.readouterr().err
    assert main([command, str(tmp_path / "run"), "--checkpoint", "latest"]) == 2
    assert "has no complete checkpoint yet" in capsys.readouterr().err
