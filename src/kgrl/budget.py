"""``KGRL_MAX_FRAMES``: a cap on every training and evaluation kgrl starts, for CI and for quick checks.

With ``KGRL_MAX_FRAMES=N`` in the environment, every training kgrl starts (``kgrl train``, each cell of
``kgrl reproduce``, ``make train`` and the benchmarks that train) trains at most ``N`` frames, every
evaluation plays at most :data:`MAX_EVAL_EPISODES` episodes, a training evaluates itself at most
:data:`MAX_EVAL_POINTS` times after frame 0, ``kgrl reproduce`` runs at most :data:`MAX_SEEDS` seed per
cell, ``vec_env: auto`` steps the envs in the training's own process, and a replay buffer holds at most
``N`` transitions. A command that caps something says so in one line on stderr, so that a variable set by
accident is seen. The docs' commands run in the tests under this cap: the pages show the commands at full
size, and the cap shortens them without changing what the reader sees.
"""

from __future__ import annotations

import os
import sys

from kgrl.errors import ConfigError

ENV_VAR = "KGRL_MAX_FRAMES"
MAX_EVAL_EPISODES = 2  # enough for the mean and minimum of an evaluation to be computed as usual
MAX_SEEDS = 1
MAX_EVAL_POINTS = 2  # evaluations during a capped training, besides frame 0's: a curve, at little cost

_announced: list[int] = []  # the cap this process said aloud (once per process)


def max_frames() -> int | None:
    """The cap ``KGRL_MAX_FRAMES`` sets, or None where it is unset or empty."""
    text = os.environ.get(ENV_VAR, "").strip()
    if not text:
        return None
    try:
        value = int(text.replace("_", ""))
    except ValueError:
        value = 0
    if value <= 0:
        raise ConfigError(f"{ENV_VAR} must be a positive whole number of frames, got '{text}'; unset it for no cap")
    return value


def announce() -> None:
    """Print, once per process, the line that says the cap is on."""
    cap = max_frames()
    if cap is None or cap in _announced:
        return
    _announced.append(cap)
    print(
        f"{ENV_VAR}={cap} caps this run at {cap} frames, {MAX_EVAL_EPISODES} evaluation episodes and "
        f"{MAX_SEEDS} seed per cell (unset {ENV_VAR} for the full run)",
        file=sys.stderr,
        flush=True,
    )


def _cap(value: int, limit: int | None) -> int:
    if limit is None or value <= limit:
        return value
    announce()
    return limit


def cap_frames(frames: int) -> int:
    """``frames``, or the cap where it is lower (said aloud)."""
    return _cap(frames, max_frames())


def cap_episodes(episodes: int) -> int:
    """Evaluation ``episodes``, or :data:`MAX_EVAL_EPISODES` under the cap where that is lower."""
    return _cap(episodes, MAX_EVAL_EPISODES if max_frames() is not None else None)


def cap_seeds(seeds: int) -> int:
    """``kgrl reproduce``'s seeds per cell, or :data:`MAX_SEEDS` under the cap where that is lower."""
    return _cap(seeds, MAX_SEEDS if max_frames() is not None else None)


def cap_eval_every(every: int, frames: int) -> int:
    """The frames between evaluations during a training of ``frames`` frames: ``every``, or under the cap at
    least ``frames / MAX_EVAL_POINTS`` (an untrained agent's evaluation plays whole episodes, each costing
    more than the capped training's frames)."""
    if max_frames() is None or every <= 0 or frames <= 0:
        return every
    return max(every, -(-frames // MAX_EVAL_POINTS))
