"""Checkpoints a killed run resumes from: written atomically, the last few kept.

``RUN_DIR/checkpoints/ckpt-<frames>/`` holds everything the rest of the run depends on:

- ``model.zip``: SB3's save (parameters, optimizers, step counter, the last observation, episode
  statistics; for :class:`~kgrl.algos.InnerPolicySAC` the inner temperature and its optimizer);
- ``replay_buffer.pkl`` (off-policy algorithms): the filled part of the replay buffer only;
- ``rng.pt``: the torch, numpy and Python random states (tensors and numbers only: read back with
  ``torch.load(weights_only=True)``, which runs no code);
- ``env.pkl``: the vectorised env itself (its envs' states and random generators), where it can be
  pickled and unpickled as it is. Envs that rebuild themselves on unpickling (Gymnasium's ``EzPickle``,
  as MuJoCo's Fetch envs do) cannot: their runs resume with fresh episodes;
- ``logger.json``: values logged but not yet written (they go into the next row), and
  ``manifest.json``: the frame count, the number of ``progress.csv`` rows written so far, the kgrl
  version.

``replay_buffer.pkl`` and ``env.pkl`` are pickles, read back with ``pickle`` as SB3 reads its own replay
buffers: resume only runs you trust, as with any SB3 model file.

A checkpoint is written into a temporary directory and renamed into place only when complete, so a
run killed while writing one resumes from the one before. Checkpoints are taken where the next
computation depends only on what they hold: at the start of a rollout (after the previous update),
so that a resumed run repeats, step for step, what the uninterrupted run would have done.
"""

from __future__ import annotations

import copy
import dataclasses
import errno
import json
import os
import pickle
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from gymnasium.utils import EzPickle
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from kgrl.envs.shm_vec_env import SharedMemoryVecEnv
from kgrl.errors import CheckpointError
from kgrl.experiments.run_dir import CHECKPOINTS, MODEL
from kgrl.rng import rng_state

MANIFEST = "manifest.json"
REPLAY_BUFFER = "replay_buffer.pkl"
RNG = "rng.pt"
ENV_STATE = "env.pkl"
LOG_STATE = "logger.json"
_PREFIX = "ckpt-"
_TMP_PREFIX = ".tmp-"


@dataclasses.dataclass(frozen=True)
class Checkpoint:
    """A complete checkpoint on disk."""

    path: Path
    frames: int
    manifest: dict[str, Any]

    @property
    def model(self) -> Path:
        return self.path / MODEL

    @property
    def replay_buffer(self) -> Path:
        return self.path / REPLAY_BUFFER

    @property
    def env_state(self) -> Path | None:
        """The pickled vec env, where the checkpoint could save it (else its run resumes with fresh episodes)."""
        return self.path / ENV_STATE if self.manifest.get("env_state") else None

    @property
    def rng(self) -> Path:
        return self.path / RNG

    @property
    def log_state(self) -> Path:
        return self.path / LOG_STATE


# --------------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------------
def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _dump(obj: Any, path: Path) -> None:
    with open(path, "wb") as f:
        pickle.dump(obj, f, protocol=pickle.HIGHEST_PROTOCOL)
        f.flush()
        os.fsync(f.fileno())


def env_state_restorable(env: VecEnv) -> bool:
    """Whether pickling ``env`` keeps its envs' states: a DummyVecEnv or SharedMemoryVecEnv of envs that
    do not rebuild themselves on unpickling (``EzPickle`` envs do)."""
    if isinstance(env, SharedMemoryVecEnv):
        return env.states_restorable()
    if not isinstance(env, DummyVecEnv):
        return False  # SubprocVecEnv's envs live in other processes
    return not any(isinstance(e.unwrapped, EzPickle) for e in env.envs)


def _plain(value: Any) -> Any:
    """A logged value as JSON; a numpy scalar keeps its dtype (the CSV writes a float32 otherwise)."""
    if isinstance(value, th.Tensor) and value.ndim == 0:
        value = value.cpu().numpy()[()]
    if isinstance(value, np.generic):
        return {"numpy": value.dtype.str, "value": value.item()}
    return value


def _unplain(value: Any) -> Any:
    if isinstance(value, dict) and set(value) == {"numpy", "value"}:
        return np.dtype(value["numpy"]).type(value["value"])
    return value


def _compact_buffer(buffer: ReplayBuffer) -> ReplayBuffer:
    """A copy of ``buffer`` whose per-entry arrays keep only the filled entries (SB3 preallocates all)."""
    size = buffer.buffer_size
    upper = size if buffer.full else buffer.pos
    out = copy.copy(buffer)  # HerReplayBuffer's __getstate__ leaves its env out of the copy
    sliced = []
    for name, value in vars(buffer).items():
        if isinstance(value, np.ndarray) and value.ndim and value.shape[0] == size:
            setattr(out, name, value[:upper].copy())
            sliced.append(name)
        elif (
            isinstance(value, dict)
            and value
            and all(isinstance(v, np.ndarray) and v.ndim and v.shape[0] == size for v in value.values())
        ):
            setattr(out, name, {k: v[:upper].copy() for k, v in value.items()})
            sliced.append(name)
    out._kgrl_compact = (upper, sliced)  # type: ignore[attr-defined]
    return out


def _expand_buffer(buffer: ReplayBuffer) -> ReplayBuffer:
    """Undo :func:`_compact_buffer`: the same arrays, zero beyond the filled entries (as SB3 allocates)."""
    upper, sliced = buffer.__dict__.pop("_kgrl_compact")
    size = buffer.buffer_size

    def full(v: np.ndarray) -> np.ndarray:
        out = np.zeros((size, *v.shape[1:]), dtype=v.dtype)
        out[:upper] = v
        return out

    for name in sliced:
        value = getattr(buffer, name)
        setattr(buffer, name, {k: full(v) for k, v in value.items()} if isinstance(value, dict) else full(value))
    return buffer


def write_checkpoint(
    model: BaseAlgorithm,
    env: VecEnv,
    run_dir: Path,
    *,
    log_rows: int,
    keep: int,
    version: str,
    extra: dict[str, Any] | None = None,
) -> Checkpoint:
    """Write a checkpoint of ``model`` (training on ``env``) into ``run_dir/checkpoints``.

    Keeps the newest ``keep`` checkpoints. A checkpoint at the same frame count as an existing one is
    the same state: the existing one is kept.

    :param log_rows: data rows of ``progress.csv`` written so far.
    :param extra: more entries for the manifest.
    :raises CheckpointError: if it cannot be written (a full disk, say); earlier checkpoints stay.
    """
    root = run_dir / CHECKPOINTS
    frames = int(model.num_timesteps)
    final = root / f"{_PREFIX}{frames:012d}"
    existing = _read_manifest(final)
    if existing is not None:
        return Checkpoint(final, frames, existing)
    tmp = root / f"{_TMP_PREFIX}{_PREFIX}{frames:012d}-{os.getpid()}"
    try:
        root.mkdir(parents=True, exist_ok=True)
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        model.save(tmp / MODEL)
        files = [MODEL]
        if isinstance(model, OffPolicyAlgorithm) and model.replay_buffer is not None:
            _dump(_compact_buffer(model.replay_buffer), tmp / REPLAY_BUFFER)
            files.append(REPLAY_BUFFER)
        th.save(rng_state(model), tmp / RNG)
        files.append(RNG)
        env_saved = env_state_restorable(env)
        if env_saved:
            try:
                _dump(env, tmp / ENV_STATE)
                files.append(ENV_STATE)
            except (pickle.PicklingError, TypeError, AttributeError):  # an env holding a lock, a socket, ...
                (tmp / ENV_STATE).unlink(missing_ok=True)
                env_saved = False  # resumes with fresh episodes, as for Fetch
        logger = model.logger
        pending = {
            "name_to_value": {k: _plain(v) for k, v in logger.name_to_value.items()},
            "name_to_count": dict(logger.name_to_count),
            "name_to_excluded": {k: list(v) if v is not None else None for k, v in logger.name_to_excluded.items()},
        }
        (tmp / LOG_STATE).write_text(json.dumps(pending))
        files.append(LOG_STATE)
        manifest = {
            "frames": frames,
            "log_rows": log_rows,
            "env_state": env_saved,
            "kgrl_version": version,
            "written": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "files": {name: (tmp / name).stat().st_size for name in files},
            **(extra or {}),
        }
        with open(tmp / MANIFEST, "w") as f:  # last: a checkpoint without it is incomplete
            json.dump(manifest, f, indent=2)
            f.flush()
            os.fsync(f.fileno())
        _fsync_dir(tmp)
        os.replace(tmp, final)
        _fsync_dir(root)
    except OSError as e:
        shutil.rmtree(tmp, ignore_errors=True)
        what = "no space left on the device" if e.errno == errno.ENOSPC else f"{type(e).__name__}: {e}"
        last = latest_checkpoint(run_dir)
        since = f"the last good checkpoint is at frame {last.frames}" if last else "there is no earlier checkpoint"
        raise CheckpointError(
            f"could not write the checkpoint at frame {frames} to '{root}' ({what}); {since}: free some space and "
            f"resume with `kgrl train --resume {run_dir}`"
        ) from e
    prune(run_dir, keep)
    return Checkpoint(final, frames, manifest)


def _read_manifest(path: Path) -> dict[str, Any] | None:
    try:
        manifest = json.loads((path / MANIFEST).read_text())
        int(manifest["frames"])
        return manifest
    except (OSError, ValueError, KeyError, TypeError):
        return None


def set_aside(ckpt: Checkpoint) -> Path:
    """Move an unreadable checkpoint out of the way (kept, for inspection, as ``.unreadable-ckpt-...``),
    so that it is neither resumed from nor counted among the kept ones, and its frame can be written again."""
    target = ckpt.path.with_name(f".unreadable-{ckpt.path.name}-{int(time.time())}")
    os.replace(ckpt.path, target)
    return target


def prune(run_dir: Path, keep: int) -> None:
    """Remove all but the newest ``keep`` complete checkpoints, and leftovers of interrupted writes
    (other than one being written by a live process)."""
    root = run_dir / CHECKPOINTS
    if not root.is_dir():
        return
    for old in list_checkpoints(run_dir)[:-keep] if keep > 0 else []:
        shutil.rmtree(old.path, ignore_errors=True)
    for tmp in root.glob(f"{_TMP_PREFIX}*"):
        pid = tmp.name.rsplit("-", 1)[-1]
        writing_elsewhere = pid.isdigit() and int(pid) != os.getpid() and _alive(int(pid))
        if not writing_elsewhere:
            shutil.rmtree(tmp, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


# --------------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------------
def list_checkpoints(run_dir: Path) -> list[Checkpoint]:
    """Complete checkpoints (those with a readable manifest), oldest first."""
    root = Path(run_dir) / CHECKPOINTS
    out = []
    for path in root.glob(f"{_PREFIX}*") if root.is_dir() else []:
        manifest = _read_manifest(path)
        if manifest is not None:  # else incomplete or damaged: not a checkpoint to resume from
            out.append(Checkpoint(path, int(manifest["frames"]), manifest))
    return sorted(out, key=lambda c: c.frames)


def latest_checkpoint(run_dir: Path) -> Checkpoint | None:
    found = list_checkpoints(run_dir)
    return found[-1] if found else None


def load_rng_state(path: Path) -> dict[str, Any]:
    try:
        return th.load(path, weights_only=True)
    except Exception as e:  # torch raises several kinds for a damaged or foreign file
        raise CheckpointError(f"random state '{path}' is missing or corrupt ({type(e).__name__}: {e})") from e


def load_log_state(path: Path) -> dict[str, Any]:
    try:
        state = json.loads(path.read_text())
        return {
            "name_to_value": {k: _unplain(v) for k, v in state["name_to_value"].items()},
            "name_to_count": dict(state["name_to_count"]),
            "name_to_excluded": {k: tuple(v) if v is not None else None for k, v in state["name_to_excluded"].items()},
        }
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise CheckpointError(f"log state '{path}' is missing or corrupt ({type(e).__name__}: {e})") from e


def load_pickle(path: Path, what: str) -> Any:
    try:
        with open(path, "rb") as f:
            return pickle.load(f)
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ImportError, ValueError) as e:
        raise CheckpointError(f"{what} '{path}' is missing or corrupt ({type(e).__name__}: {e})") from e


def restore_buffer(model: OffPolicyAlgorithm, path: Path, truncate_last_trajectory: bool) -> None:
    """Load a buffer written by :func:`write_checkpoint` into ``model`` (as SB3's ``load_replay_buffer``)."""
    buffer = load_pickle(path, "replay buffer")
    if not isinstance(buffer, ReplayBuffer):
        raise CheckpointError(f"replay buffer '{path}' holds a {type(buffer).__name__}, not an SB3 replay buffer")
    model.replay_buffer = _expand_buffer(buffer)
    if isinstance(buffer, HerReplayBuffer):
        buffer.set_env(model.get_env())
        if truncate_last_trajectory:
            buffer.truncate_last_trajectory()
    buffer.device = model.device


class RunCheckpoints(BaseCallback):
    """Checkpoints every ``every_frames`` frames and/or ``every_minutes`` minutes, at rollout starts.

    The first rollout start of a run always writes one, so that a run that fails early has a state
    to resume from. :meth:`request_stop` (Ctrl-C) writes one at the next rollout start and stops.

    :param write: writes a checkpoint of the model (the runner knows the env, the log and the run dir).
    """

    def __init__(self, write: Any, every_frames: int = 0, every_minutes: float = 0.0):
        super().__init__()
        self.write = write
        self.every_frames = every_frames
        self.every_seconds = every_minutes * 60.0
        self.last: Checkpoint | None = None
        self.stop_requested = False
        self.stopped = False
        self._since_frames = 0
        self._since_time = time.monotonic()

    def request_stop(self) -> None:
        self.stop_requested = True

    def _on_rollout_start(self) -> None:
        frames = self.num_timesteps
        due = (
            self.last is None
            or self.stop_requested
            or (self.every_frames > 0 and frames - self._since_frames >= self.every_frames)
            or (self.every_seconds > 0 and time.monotonic() - self._since_time >= self.every_seconds)
        )
        if due:
            self.last = self.write(self.model)
            self._since_frames, self._since_time = frames, time.monotonic()
        if self.stop_requested:
            self.stopped = True

    def _on_step(self) -> bool:
        return not self.stopped
