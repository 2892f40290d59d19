"""Knowledge that tests give as ``tests.user_knowledge:NAME``, as a user gives their own (``module:function``)."""

from __future__ import annotations

import glob
import os
import signal
import time

import torch as th

CALLS: list[int] = []  # the batch size of each call of counted_lean


def lean(obs: th.Tensor) -> th.Tensor:
    """CartPole: push the cart the way the pole leans (a mask over the 2 actions)."""
    mask = th.zeros(obs.shape[0], 2, device=obs.device)
    mask[obs[:, 2] > 0, 1] = 1
    mask[obs[:, 2] <= 0, 0] = 1
    return mask


def lean_or_die(obs: th.Tensor) -> th.Tensor:
    """``lean``; but once a checkpoint matches the glob $KGRL_TEST_KILL_AFTER, the first time only (while the
    marker file $KGRL_TEST_KILL_MARKER does not exist), it kills its own process with SIGKILL, as the OOM
    killer would (or sends it the signal named by $KGRL_TEST_KILL_SIGNAL, e.g. SIGINT: a Ctrl-C)."""
    marker, after = os.environ.get("KGRL_TEST_KILL_MARKER"), os.environ.get("KGRL_TEST_KILL_AFTER")
    if marker and after and not os.path.exists(marker) and glob.glob(after):
        with open(marker, "w") as f:
            f.write(str(os.getpid()))
        os.kill(os.getpid(), getattr(signal, os.environ.get("KGRL_TEST_KILL_SIGNAL", "SIGKILL")))
    return lean(obs)


def lean_until_released(obs: th.Tensor) -> th.Tensor:
    """``lean``; but once a checkpoint matches the glob $KGRL_TEST_HOLD_AFTER, it waits (up to two minutes)
    until the file $KGRL_TEST_RELEASE exists: a run held mid-training, its run directory locked, for as
    long as a test needs."""
    release, after = os.environ.get("KGRL_TEST_RELEASE"), os.environ.get("KGRL_TEST_HOLD_AFTER")
    if release and after and glob.glob(after):
        deadline = time.monotonic() + 120
        while not os.path.exists(release) and time.monotonic() < deadline:
            time.sleep(0.01)
    return lean(obs)


lean.kgrl_kind = "mask"  # type: ignore[attr-defined]
lean_or_die.kgrl_kind = "mask"  # type: ignore[attr-defined]
lean_until_released.kgrl_kind = "mask"  # type: ignore[attr-defined]


def broken(obs: th.Tensor) -> th.Tensor:
    """A knowledge function with a bug: the failed-cell test."""
    raise RuntimeError("this rule is broken on purpose")


broken.kgrl_kind = "mask"  # type: ignore[attr-defined]


def counted_lean(obs: th.Tensor) -> th.Tensor:
    """``lean``, recording each call's batch size in ``CALLS``."""
    CALLS.append(obs.shape[0])
    return lean(obs)


counted_lean.kgrl_kind = "mask"  # type: ignore[attr-defined]


LAVA = 9  # minigrid.core.constants.OBJECT_TO_IDX["lava"]
FORWARD = 2


def no_lava_ahead(obs: th.Tensor) -> th.Tensor:
    """MiniGrid regulation: never step forward onto a lava cell (the allowed actions, 1 allowed)."""
    img = obs["image"] if isinstance(obs, dict) else obs
    v = img.shape[-1]
    allowed = th.ones(img.shape[0], 7, dtype=th.bool, device=img.device)
    allowed[:, FORWARD] = img[:, 0, v // 2, v - 2] != LAVA  # the cell right in front of the agent
    return allowed
