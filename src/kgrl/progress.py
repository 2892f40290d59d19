"""Training progress in frames: a one-line bar on a terminal, plain lines elsewhere (a log file, CI).

SB3 trains whole rollouts (PPO, A2C) or whole ``train_freq`` steps of every env (SAC), so a run ends at
the first such boundary at or past its budget; :func:`frames_to_reach` says where, so that the bar's
total is the frame count the run will reach, and the bar ends at it.
"""

from __future__ import annotations

import inspect
import sys
import time
from typing import Any, TextIO

from stable_baselines3.common.callbacks import BaseCallback

PLAIN_PARTS = 10  # without a terminal: a line every tenth of the way ...
PLAIN_SECONDS = 60.0  # ... or every minute, whichever comes first
BAR_SECONDS = 0.2  # on a terminal: the bar is redrawn at most this often


def frames_per_step(algo_cls: type, n_envs: int, algo_kwargs: dict[str, Any]) -> int:
    """The frames SB3's ``learn`` adds at a time: one rollout (``n_steps`` of every env) for an on-policy
    algorithm, ``train_freq`` steps of every env for an off-policy one (1 where it counts episodes)."""
    from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

    def default(name: str, fallback: Any) -> Any:  # SB3's default, from the first class in the MRO that names it
        for cls in algo_cls.__mro__:
            param = inspect.signature(cls.__init__).parameters.get(name) if "__init__" in vars(cls) else None
            if param is not None and param.default is not inspect.Parameter.empty:
                return param.default
        return fallback

    if issubclass(algo_cls, OnPolicyAlgorithm):
        return int(algo_kwargs.get("n_steps", default("n_steps", 1))) * n_envs
    freq = algo_kwargs.get("train_freq", default("train_freq", 1))
    if isinstance(freq, (tuple, list)):
        freq = freq[0] if str(freq[1]) == "step" else 1
    return int(freq) * n_envs


def frames_to_reach(budget: int, step: int) -> int:
    """The frame count a run with this ``budget`` ends at: the first multiple of ``step`` at or past it."""
    return -(-budget // step) * step if budget > 0 else 0


def duration(seconds: float) -> str:
    """``42 s``, ``12 min`` or ``3.5 h``."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 90 * 60:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


class FrameProgress(BaseCallback):
    """Frames trained out of ``total``, frames/s and the time left: a bar redrawn in place where ``stream``
    is a terminal, else a plain line every tenth of the way or every minute, and one at the end.

    :param total: the frame count the run ends at (:func:`frames_to_reach`).
    :param stream: default ``sys.stdout``.
    """

    def __init__(self, total: int, stream: TextIO | None = None):
        super().__init__()
        self.total = total
        self.stream = stream if stream is not None else sys.stdout
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._start_frames = 0
        self._start = self._last_draw = 0.0
        self._next_part = 1  # the next tenth of the way to say

    def _on_training_start(self) -> None:
        self._start_frames = int(self.num_timesteps)
        self._start = self._last_draw = time.perf_counter()
        self._next_part = self._part(self._start_frames) + 1

    def _part(self, frames: int) -> int:
        """The tenths of the way ``frames`` has come (whole ones)."""
        return frames * PLAIN_PARTS // self.total if self.total else PLAIN_PARTS

    def line(self, frames: int, now: float) -> str:
        """``frames N/TOTAL (P%), R frames/s, about T left``."""
        elapsed = now - self._start
        rate = (frames - self._start_frames) / elapsed if elapsed > 0 else 0.0
        pct = 100.0 * frames / self.total if self.total else 100.0
        text = f"frames {frames:,}/{self.total:,} ({pct:.0f}%)"
        if rate > 0:
            text += f", {rate:,.0f} frames/s" if rate >= 10 else f", {rate:.2g} frames/s"
            if frames < self.total:
                text += f", about {duration((self.total - frames) / rate)} left"
        return text

    def _on_step(self) -> bool:
        frames, now = int(self.num_timesteps), time.perf_counter()
        if self.tty:
            if now - self._last_draw >= BAR_SECONDS:
                self.stream.write("\r" + self.line(frames, now) + "\033[K")
                self.stream.flush()
                self._last_draw = now
        elif frames < self.total and (self._part(frames) >= self._next_part or now - self._last_draw >= PLAIN_SECONDS):
            print(self.line(frames, now), file=self.stream, flush=True)
            self._last_draw = now
            self._next_part = self._part(frames) + 1
        return True

    def _on_training_end(self) -> None:
        frames, now = int(self.num_timesteps), time.perf_counter()
        text = self.line(frames, now) + f" in {duration(now - self._start)}"
        if self.tty:
            self.stream.write("\r" + text + "\033[K\n")
            self.stream.flush()
        elif frames != self._start_frames:
            print(text, file=self.stream, flush=True)
