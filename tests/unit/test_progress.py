"""Training progress in frames (kgrl.progress): where a run ends, and the lines that say how far it is."""

from __future__ import annotations

import io
from types import SimpleNamespace

import pytest
from stable_baselines3 import A2C, PPO, SAC

from kgrl import progress
from kgrl.algos import KGRLPPO
from kgrl.experiments.config import resolve_config
from kgrl.experiments.runner import planned_frames
from kgrl.progress import FrameProgress, frames_per_step, frames_to_reach


def test_a_run_ends_at_its_budget_rounded_up_to_what_sb3_trains_at_a_time():
    assert frames_per_step(PPO, 16, {"n_steps": 128}) == 2048
    assert (
        frames_per_step(KGRLPPO, 4, {})
        == 4
        * PPO(  # kgrl's subclass: SB3's default n_steps
            "MlpPolicy", "CartPole-v1", device="cpu"
        ).n_steps
    )
    assert frames_per_step(A2C, 2, {}) == 10  # A2C's 5 steps
    assert frames_per_step(SAC, 1, {}) == 1
    assert frames_per_step(SAC, 2, {"train_freq": [4, "step"]}) == 8
    assert frames_per_step(SAC, 2, {"train_freq": [1, "episode"]}) == 2
    assert frames_to_reach(300_000, 2048) == 301_056  # make train's budget, 147 rollouts
    assert frames_to_reach(4096, 2048) == 4096
    assert frames_to_reach(0, 2048) == 0
    cfg = resolve_config("MiniGrid-DoorKey-5x5-v0", "ppo", overrides={"timesteps": 300_000})
    assert planned_frames(cfg) == 301_056


class _Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _run(bar: FrameProgress, clock: _Clock, frames: list[int], seconds_per_step: float) -> None:
    model = SimpleNamespace(num_timesteps=0, get_env=lambda: None, logger=None)
    bar.init_callback(model)  # type: ignore[arg-type]
    bar.on_training_start({}, {})
    for f in frames:
        clock.now += seconds_per_step
        model.num_timesteps = f
        bar.on_step()
    bar.on_training_end()


def test_plain_lines_every_tenth_and_one_at_the_budget(monkeypatch):
    clock = _Clock()
    monkeypatch.setattr(progress.time, "perf_counter", clock)
    out = io.StringIO()  # not a terminal
    _run(FrameProgress(1000, out), clock, list(range(50, 1001, 50)), seconds_per_step=0.5)
    lines = out.getvalue().splitlines()
    assert [line.split()[1] for line in lines] == [f"{f:,}/1,000" for f in range(100, 1001, 100)]
    assert "\r" not in out.getvalue()
    assert lines[0] == "frames 100/1,000 (10%), 100 frames/s, about 9 s left"
    assert lines[-1] == "frames 1,000/1,000 (100%), 100 frames/s in 10 s"


def test_a_plain_line_every_minute_on_a_slow_run(monkeypatch):
    clock = _Clock()
    monkeypatch.setattr(progress.time, "perf_counter", clock)
    out = io.StringIO()
    _run(FrameProgress(10_000, out), clock, [1, 2, 3, 4], seconds_per_step=61)
    lines = out.getvalue().splitlines()
    assert len(lines) == 5  # one a minute, then the end
    assert lines[0].startswith("frames 1/10,000 (0%), 0.016 frames/s, about")


def test_on_a_terminal_one_line_redrawn_in_place(monkeypatch):
    clock = _Clock()
    monkeypatch.setattr(progress.time, "perf_counter", clock)

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    out = Terminal()
    _run(FrameProgress(2048, out), clock, [512, 1024, 1536, 2048], seconds_per_step=1.0)
    text = out.getvalue()
    assert text.count("\n") == 1 and text.endswith("\n")
    assert text.rsplit("\r", 1)[1].startswith("frames 2,048/2,048 (100%), 512 frames/s in 4 s")


@pytest.mark.parametrize("total", [0, 1])
def test_nothing_past_the_total(monkeypatch, total):
    clock = _Clock()
    monkeypatch.setattr(progress.time, "perf_counter", clock)
    out = io.StringIO()
    _run(FrameProgress(total, out), clock, [total], seconds_per_step=1.0)
    assert all(f"{total:,}/{total:,}" in line for line in out.getvalue().splitlines())
