"""Checkpoints a killed run resumes from: written atomically, the last few kept.

``RUN_DIR/checkpoints/ckpt-<frames>/`` holds everything the rest of the run depends on:

- ``model.zip``: SB3's save (parameters, optimizers, step counter, the last observation, episode
  statistics; for :class:`~kgrl.algos.InnerPolicySAC` the inner temperature and its optimizer);
- ``replay_buffer.npz`` and ``replay_buffer.json`` (off-policy algorithms): the filled part of the
  replay buffer's arrays (HER's episode bounds too), read back with ``numpy.load(allow_pickle=False)``,
  and its position and other scalars as JSON. The rest of the buffer (its spaces, its env) is the
  model's own: the arrays are loaded into the buffer the loaded model builds;
- ``rng.pt``: the torch, numpy and Python random states (tensors and numbers only: read back with
  ``torch.load(weights_only=True)``, which runs no code);
- ``env.pkl``: the vectorised env itself (its envs' states and random generators), where it can be
  pickled and unpickled as it is. Envs that rebuild themselves on unpickling (Gymnasium's ``EzPickle``,
  as MuJoCo's Fetch envs do) cannot: their runs resume with fresh episodes;
- ``logger.json``: values logged but not yet written (they go into the next row), and
  ``manifest.json``: the frame count, the number of ``progress.csv`` rows written so far, the kgrl
  version, the checkpoint format and the SHA-256 of ``env.pkl``.

``env.pkl`` is the one pickle: an env's state is whatever objects its code keeps. Resume unpickles it
only if its owner is the user resuming and its bytes have the hash the manifest recorded when it was
written (:func:`load_env_state`); it is still code to run, so resume only run directories you wrote.

A checkpoint is written into a temporary directory and renamed into place only when complete, so a
run killed while writing one resumes from the one before. Checkpoints are taken where the next
computation depends only on what they hold: at the start of a rollout (after the previous update),
so that a resumed run repeats, step for step, what the uninterrupted run would have done.
"""

from __future__ import annotations

import dataclasses
import errno
import hashlib
import importlib.metadata
import json
import os
import pickle
import platform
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

from kgrl.atomic import fsync_dir, write_new
from kgrl.envs.shm_vec_env import SharedMemoryVecEnv
from kgrl.errors import CheckpointError, CheckpointIncompatibleError, RunDirError
from kgrl.experiments.run_dir import MODEL, RunDir, as_run_dir
from kgrl.rng import rng_state

MANIFEST = "manifest.json"
REPLAY_BUFFER = "replay_buffer.npz"
REPLAY_STATE = "replay_buffer.json"
PICKLED_REPLAY_BUFFER = "replay_buffer.pkl"  # the older format's, refused (:func:`check_format`)
RNG = "rng.pt"
ENV_STATE = "env.pkl"
LOG_STATE = "logger.json"
_PREFIX = "ckpt-"
_TMP_PREFIX = ".tmp-"
_ASIDE_PREFIX = ".unreadable-"  # a damaged checkpoint, kept for inspection
_INCOMPLETE_PREFIX = ".incomplete-"  # a folder without a valid manifest that a new checkpoint needed the name of
# The packages whose classes a checkpoint's pickles (model.zip, env.pkl) name: recorded in the manifest, so
# that a checkpoint that cannot be unpickled here says which versions differ.
PACKAGES = (
    "kgrl",
    "stable-baselines3",
    "torch",
    "numpy",
    "gymnasium",
    "minigrid",
    "gymnasium-robotics",
    "mujoco",
    "cloudpickle",
)
# The checkpoint's layout. Format 1 (no "checkpoint_format" in the manifest) pickled the replay buffer
# and recorded no hash of env.pkl; it is refused rather than unpickled.
CHECKPOINT_FORMAT = 2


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
        """The replay buffer's arrays (its scalars are in :attr:`replay_state`)."""
        return self.path / REPLAY_BUFFER

    @property
    def replay_state(self) -> Path:
        return self.path / REPLAY_STATE

    @property
    def format(self) -> int:
        return int(self.manifest.get("checkpoint_format", 1))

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
def package_versions() -> dict[str, str]:
    """The installed versions of :data:`PACKAGES` (those installed), and Python's."""
    found = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            found[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            continue
    return found


def differing_packages(manifest: dict[str, Any]) -> str:
    """What differs between the packages that wrote a checkpoint and those here, with what to install; or
    that the manifest does not say."""
    written = manifest.get("packages")
    if not isinstance(written, dict):
        return "its manifest does not record the package versions that wrote it"
    here = package_versions()
    diff = {str(n)[:40]: str(v)[:40] for n, v in written.items() if here.get(n) != v}
    if not diff:
        return (
            "it was written with the package versions installed here, so the code of a class it names changed "
            "another way (an edited or moved env class): restore that code"
        )
    listed = ", ".join(f"{n} {v} (here {here.get(n, 'not installed')})" for n, v in diff.items())
    pins = " ".join(f"{n}=={v}" for n, v in diff.items() if n != "python")
    return f"it was written with {listed}" + (f": install those (pip install {pins})" if pins else "")


def env_state_restorable(env: VecEnv) -> bool:
    """Whether pickling ``env`` keeps its envs' states: a DummyVecEnv or SharedMemoryVecEnv of envs that
    do not rebuild themselves on unpickling (``EzPickle`` envs do)."""
    if isinstance(env, SharedMemoryVecEnv):
        return env.states_restorable()
    if not isinstance(env, DummyVecEnv):
        return False  # SubprocVecEnv's envs live in other processes
    return not any(isinstance(e.unwrapped, EzPickle) for e in env.envs)


_SCALARS = (bool, int, float, str, type(None))


def _to_json(value: Any) -> Any:
    """A value as JSON that reads back as it was (:func:`_from_json`): numpy arrays and scalars tagged with
    their dtype, dicts and lists tagged so that a tag cannot be mistaken for a dict of the data.

    For the values logged but not yet written (a numpy scalar keeps its dtype: the CSV writes a float32
    otherwise) and the info dicts HER keeps with ``copy_info_dict``.

    :raises TypeError: for a value of another type (an object JSON cannot hold without pickling).
    """
    if isinstance(value, th.Tensor) and value.ndim == 0:
        value = value.cpu().numpy()[()]
    if isinstance(value, np.ndarray):
        return {"ndarray": value.dtype.str, "shape": list(value.shape), "values": value.reshape(-1).tolist()}
    if isinstance(value, np.generic):
        return {"numpy": value.dtype.str, "value": value.item()}
    if isinstance(value, dict):
        return {"dict": [[str(k), _to_json(v)] for k, v in value.items()]}
    if isinstance(value, (list, tuple)):
        return {"list": [_to_json(v) for v in value]}
    if type(value) in _SCALARS:  # exactly: an enum of ints would come back as a plain int
        return value
    raise TypeError(f"a value of type {type(value).__name__}")


def _from_json(value: Any) -> Any:
    """The value :func:`_to_json` wrote. A list or a dict without a tag is itself, as an earlier kgrl wrote
    a logged list or dict (it tagged numpy scalars only)."""
    if not isinstance(value, dict):
        return value
    keys = set(value)
    if keys == {"numpy", "value"}:
        return np.dtype(value["numpy"]).type(value["value"])
    if keys == {"ndarray", "shape", "values"}:
        return np.asarray(value["values"], dtype=np.dtype(value["ndarray"])).reshape(value["shape"])
    if keys == {"dict"}:
        return {k: _from_json(v) for k, v in value["dict"]}
    if keys == {"list"}:
        return [_from_json(v) for v in value["list"]]
    return value


def _write_buffer(buffer: ReplayBuffer, arrays_path: Path, state_path: Path) -> None:
    """The filled entries of ``buffer``'s arrays (SB3 preallocates all) to ``arrays_path``, its scalars to
    ``state_path``. Objects that are the model's (spaces, device, HER's env) are not written."""
    size = buffer.buffer_size
    upper = size if buffer.full else buffer.pos
    arrays: dict[str, np.ndarray] = {}
    entries: list[dict[str, Any]] = []
    scalars: dict[str, Any] = {}
    infos = None

    def add(attr: str, key: str | None, value: np.ndarray) -> None:
        per_entry = value.ndim > 0 and value.shape[0] == size
        name = f"a{len(entries)}"
        arrays[name] = value[:upper] if per_entry else value
        entries.append({"array": name, "attr": attr, "key": key, "per_entry": per_entry})

    for attr, value in vars(buffer).items():
        if isinstance(value, np.ndarray) and value.dtype == object:
            if attr == "infos" and isinstance(buffer, HerReplayBuffer) and buffer.copy_info_dict:
                infos = [[_to_json(i) for i in row] for row in value[:upper]]
            continue  # without copy_info_dict, HER's infos are empty dicts, as the loaded buffer's
        if isinstance(value, np.ndarray):
            add(attr, None, value)
        elif isinstance(value, dict) and value and all(isinstance(v, np.ndarray) for v in value.values()):
            for key, v in value.items():
                add(attr, key, v)
        elif type(value) in _SCALARS:  # exactly: an enum of ints is a setting of the model's, not state
            scalars[attr] = value
    state = {"class": type(buffer).__name__, "entries": entries, "scalars": scalars, "filled": upper, "infos": infos}
    write_new(arrays_path, lambda f: np.savez(f, **arrays))
    write_new(state_path, json.dumps(state))


def write_checkpoint(
    model: BaseAlgorithm,
    env: VecEnv,
    run_dir: str | Path | RunDir,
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
    root = as_run_dir(run_dir).checkpoints
    frames = int(model.num_timesteps)
    final = root / f"{_PREFIX}{frames:012d}"
    existing = _read_manifest(final)
    if existing is not None:
        return Checkpoint(final, frames, existing)
    tmp = root / f"{_TMP_PREFIX}{_PREFIX}{frames:012d}-{os.getpid()}"
    try:
        _make_folder(root, tmp, final)
        written = _write_state(model, env, tmp)
        manifest = _manifest(frames, log_rows, version, written, tmp, extra)
        write_new(tmp / MANIFEST, json.dumps(manifest, indent=2))  # last: a checkpoint without it is incomplete
        _move_into_place(tmp, final)
    except OSError as e:
        shutil.rmtree(tmp, ignore_errors=True)
        raise _write_failed(e, frames, run_dir) from e
    prune(run_dir, keep)
    return Checkpoint(final, frames, manifest)


@dataclasses.dataclass(frozen=True)
class _Written:
    """What :func:`_write_state` wrote, for the manifest."""

    files: list[str]
    model_sha256: str
    env_state_sha256: str | None  # None: the env could not be saved (its run resumes with fresh episodes)


def _make_folder(root: Path, tmp: Path, final: Path) -> None:
    """An empty temporary folder to write the checkpoint into, with the final name free."""
    root.mkdir(parents=True, exist_ok=True)
    _make_room(final)
    shutil.rmtree(tmp, ignore_errors=True)  # a leftover of a killed writer with this pid
    tmp.mkdir()


def _write_state(model: BaseAlgorithm, env: VecEnv, folder: Path) -> _Written:
    """Everything of the checkpoint but its manifest, into ``folder``: the model, its replay buffer, the
    random states, the env (where it can be pickled whole) and the log values not yet written."""
    write_new(folder / MODEL, model.save)  # SB3's save takes an open binary file as well as a path
    files = [MODEL]
    model_hash = _sha256(folder / MODEL)
    if isinstance(model, OffPolicyAlgorithm) and model.replay_buffer is not None:
        try:
            _write_buffer(model.replay_buffer, folder / REPLAY_BUFFER, folder / REPLAY_STATE)
        except TypeError as e:  # an info dict HER keeps (copy_info_dict) holding an object
            raise CheckpointError(
                f"the replay buffer's infos hold {e}, which a checkpoint cannot save without pickling; "
                "set replay_buffer_kwargs.copy_info_dict: false"
            ) from e
        files += [REPLAY_BUFFER, REPLAY_STATE]
    write_new(folder / RNG, lambda f: th.save(rng_state(model), f))
    files.append(RNG)
    env_hash = _write_env(env, folder / ENV_STATE)
    if env_hash is not None:
        files.append(ENV_STATE)
    write_new(folder / LOG_STATE, json.dumps(_log_state(model)))
    files.append(LOG_STATE)
    return _Written(files, model_hash, env_hash)


def _write_env(env: VecEnv, path: Path) -> str | None:
    """Pickle ``env`` to ``path`` where that keeps its envs' states: the SHA-256 of the file, else None."""
    if not env_state_restorable(env):
        return None
    try:
        write_new(path, lambda f: pickle.dump(env, f, protocol=pickle.HIGHEST_PROTOCOL))
    except (pickle.PicklingError, TypeError, AttributeError):  # an env holding a lock, a socket, ...
        path.unlink(missing_ok=True)
        return None  # resumes with fresh episodes, as for Fetch
    return _sha256(path)


def _log_state(model: BaseAlgorithm) -> dict[str, Any]:
    """The values logged but not yet written: they go into the next row of ``progress.csv``."""
    logger = model.logger
    return {
        "name_to_value": {k: _to_json(v) for k, v in logger.name_to_value.items()},
        "name_to_count": dict(logger.name_to_count),
        "name_to_excluded": {k: list(v) if v is not None else None for k, v in logger.name_to_excluded.items()},
    }


def _manifest(
    frames: int, log_rows: int, version: str, written: _Written, folder: Path, extra: dict[str, Any] | None
) -> dict[str, Any]:
    return {
        "frames": frames,
        "log_rows": log_rows,
        "env_state": written.env_state_sha256 is not None,
        "env_state_sha256": written.env_state_sha256,
        "model_sha256": written.model_sha256,
        "checkpoint_format": CHECKPOINT_FORMAT,
        "kgrl_version": version,
        "packages": package_versions(),
        "written": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "files": {name: (folder / name).stat().st_size for name in written.files},
        **(extra or {}),
    }


def _move_into_place(tmp: Path, final: Path) -> None:
    """Rename the complete folder ``tmp`` to ``final``, its files and the rename flushed to disk first."""
    fsync_dir(tmp)
    os.replace(tmp, final)
    fsync_dir(final.parent)


def _write_failed(e: OSError, frames: int, run_dir: str | Path | RunDir) -> CheckpointError:
    what = "no space left on the device" if e.errno == errno.ENOSPC else f"{type(e).__name__}: {e}"
    last = latest_checkpoint(run_dir)
    since = f"the last good checkpoint is at frame {last.frames}" if last else "there is no earlier checkpoint"
    return CheckpointError(
        f"could not write the checkpoint at frame {frames} to '{as_run_dir(run_dir).checkpoints}' ({what}); {since}: "
        f"free some space and resume with `kgrl train --resume {run_dir}`"
    )


def _make_room(final: Path) -> None:
    """Free the name of a checkpoint about to be written where a folder without a valid manifest is (a
    write killed before its manifest, or damage): an empty one is removed, another moved aside (kept as
    ``.incomplete-ckpt-...``), so that it never blocks the run."""
    if not os.path.lexists(final):
        return
    try:
        final.rmdir()  # only if empty (and not a link: rmdir refuses one)
    except OSError:
        os.replace(final, final.with_name(f"{_INCOMPLETE_PREFIX}{final.name}-{time.time_ns()}"))


def incomplete_checkpoints(run_dir: str | Path | RunDir) -> list[Path]:
    """Checkpoint folders without a valid manifest: not resumed from (a resume says so)."""
    root = as_run_dir(run_dir).checkpoints
    return sorted(p for p in root.glob(f"{_PREFIX}*") if _read_manifest(p) is None) if root.is_dir() else []


def set_aside_checkpoints(run_dir: str | Path | RunDir) -> list[Path]:
    """Checkpoints set aside as damaged or incomplete, kept in ``checkpoints/`` for inspection."""
    root = as_run_dir(run_dir).checkpoints
    if not root.is_dir():
        return []
    return sorted([*root.glob(f"{_ASIDE_PREFIX}*"), *root.glob(f"{_INCOMPLETE_PREFIX}*")])


def clear_checkpoints(run_dir: str | Path | RunDir) -> list[Path]:
    """What ``--overwrite`` removes of the checkpoints: the complete ones and leftovers of interrupted writes.
    Those set aside are kept (a resume under other package versions set them aside before this kgrl
    told the two apart): returns them, for the caller to say so."""
    root = as_run_dir(run_dir).checkpoints
    for path in [*root.glob(f"{_PREFIX}*"), *root.glob(f"{_TMP_PREFIX}*")] if root.is_dir() else []:
        if path.is_symlink():
            path.unlink()
        else:
            shutil.rmtree(path, ignore_errors=True)
    return set_aside_checkpoints(run_dir)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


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
    target = ckpt.path.with_name(f"{_ASIDE_PREFIX}{ckpt.path.name}-{int(time.time())}")
    os.replace(ckpt.path, target)
    return target


def prune(run_dir: str | Path | RunDir, keep: int) -> None:
    """Remove all but the newest ``keep`` complete checkpoints, and leftovers of interrupted writes
    (other than one being written by a live process)."""
    root = as_run_dir(run_dir).checkpoints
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
def list_checkpoints(run_dir: str | Path | RunDir) -> list[Checkpoint]:
    """Complete checkpoints (those with a readable manifest), oldest first."""
    root = as_run_dir(run_dir).checkpoints
    out = []
    for path in root.glob(f"{_PREFIX}*") if root.is_dir() else []:
        manifest = _read_manifest(path)
        if manifest is not None:  # else incomplete or damaged: not a checkpoint to resume from
            out.append(Checkpoint(path, int(manifest["frames"]), manifest))
    return sorted(out, key=lambda c: c.frames)


def latest_checkpoint(run_dir: str | Path | RunDir) -> Checkpoint | None:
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
            "name_to_value": {k: _from_json(v) for k, v in state["name_to_value"].items()},
            "name_to_count": dict(state["name_to_count"]),
            "name_to_excluded": {k: tuple(v) if v is not None else None for k, v in state["name_to_excluded"].items()},
        }
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise CheckpointError(f"log state '{path}' is missing or corrupt ({type(e).__name__}: {e})") from e


def check_format(ckpt: Checkpoint, run_dir: str | Path | RunDir) -> None:
    """Raise :class:`~kgrl.errors.RunDirError` for a checkpoint of the older format, whose replay buffer is a
    pickle: it is refused, not unpickled, and left where it is."""
    if ckpt.format != CHECKPOINT_FORMAT:
        raise RunDirError(
            f"the checkpoint at frame {ckpt.frames} of '{run_dir}' is in an older checkpoint format "
            f"({PICKLED_REPLAY_BUFFER} and an env state without a recorded hash), which kgrl does not unpickle; "
            f"finish the run with the kgrl that wrote it (kgrl {ckpt.manifest.get('kgrl_version', '?')}), or "
            f"start it again with `kgrl train --overwrite`"
        )


def check_pickle(ckpt: Checkpoint, name: str, hash_key: str) -> Path:
    """Show that a pickle of the checkpoint (``model.zip``, ``env.pkl``) is the file the checkpoint wrote,
    before anything unpickles it: a plain file (not a link), owned, as the manifest and the checkpoint's
    folder are, by the user resuming, with the SHA-256 the manifest recorded under ``hash_key``.

    A checkpoint written before its manifest recorded ``model_sha256`` has its ``model.zip`` owner-checked only.

    :raises CheckpointError: if it is missing, a link, someone else's, or changed.
    """
    path = ckpt.path / name
    try:
        if path.is_symlink():
            raise CheckpointError(f"'{path}' is a symbolic link; kgrl unpickles only the files a checkpoint wrote")
        owners = {p.name or str(p): p.stat().st_uid for p in (path, ckpt.path / MANIFEST, ckpt.path)}
        found = _sha256(path)
    except OSError as e:
        if isinstance(e, CheckpointError):
            raise
        raise CheckpointError(f"'{path}' is missing or unreadable ({type(e).__name__}: {e})") from e
    others = {n: uid for n, uid in owners.items() if uid != os.getuid()}
    if others:
        raise CheckpointError(
            f"'{path}': {', '.join(f'{n} belongs to uid {u}' for n, u in others.items())}, not to you "
            f"(uid {os.getuid()}); kgrl unpickles only checkpoints its own user wrote"
        )
    expected = ckpt.manifest.get(hash_key)
    if (expected is not None or name == ENV_STATE) and found != expected:
        raise CheckpointError(
            f"'{path}' is not the file its checkpoint wrote (its SHA-256 differs from the manifest's); "
            "it was changed or damaged, and is not unpickled"
        )
    return path


def check_model(ckpt: Checkpoint) -> Path:
    """:func:`check_pickle` for the checkpoint's ``model.zip`` (SB3 cloudpickles some of a model's objects)."""
    return check_pickle(ckpt, MODEL, "model_sha256")


def incompatible(ckpt: Checkpoint, what: str, e: BaseException) -> CheckpointIncompatibleError:
    """The error for a whole checkpoint that names a class that cannot be found here (ImportError,
    AttributeError while unpickling): not damage, so it is left where it is."""
    return CheckpointIncompatibleError(
        f"the checkpoint at frame {ckpt.frames} is whole, but its {what} cannot be unpickled with the packages "
        f"installed here ({type(e).__name__}: {' '.join(str(e).split())[:160]}); {differing_packages(ckpt.manifest)}"
    )


def load_env_state(ckpt: Checkpoint) -> Any:
    """Unpickle the checkpoint's env, once :func:`check_pickle` shows its file is the one the checkpoint wrote.

    :raises CheckpointIncompatibleError: if it names a class that cannot be found here (other package versions).
    :raises CheckpointError: if it is missing, changed, someone else's, or does not unpickle.
    """
    path = check_pickle(ckpt, ENV_STATE, "env_state_sha256")
    try:
        with open(path, "rb") as f:
            return pickle.load(f)
    except (ImportError, AttributeError) as e:  # ModuleNotFoundError is an ImportError
        raise incompatible(ckpt, ENV_STATE, e) from e
    except (OSError, pickle.UnpicklingError, EOFError, ValueError) as e:
        raise CheckpointError(f"env state '{path}' is corrupt ({type(e).__name__}: {e})") from e


def restore_buffer(model: OffPolicyAlgorithm, ckpt: Checkpoint, truncate_last_trajectory: bool) -> None:
    """Load the buffer written by :func:`write_checkpoint` into the buffer ``model`` built on loading.

    The arrays are read with ``allow_pickle=False``: a file holding objects is refused, and nothing in it runs.

    :raises CheckpointError: if the files are missing, damaged, or do not fit the model's buffer.
    """
    buffer = model.replay_buffer
    where = ckpt.replay_buffer
    try:
        state = json.loads(ckpt.replay_state.read_text())
        with np.load(where, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except (OSError, ValueError, EOFError, KeyError) as e:  # a pickled object array raises ValueError here
        raise CheckpointError(f"replay buffer '{where}' is missing or corrupt ({type(e).__name__}: {e})") from e
    if buffer is None or state.get("class") != type(buffer).__name__:
        found = type(buffer).__name__ if buffer is not None else "no buffer"
        raise CheckpointError(f"replay buffer '{where}' holds a {state.get('class')}; the model has {found}")
    try:
        _fill(buffer, state, arrays)
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as e:
        raise CheckpointError(
            f"replay buffer '{where}' does not fit the model's {type(buffer).__name__} ({type(e).__name__}: {e})"
        ) from e
    if isinstance(buffer, HerReplayBuffer) and truncate_last_trajectory:
        buffer.truncate_last_trajectory()


def _check_position(buffer: ReplayBuffer, state: dict[str, Any]) -> None:
    """Refuse a saved position the buffer cannot have: SB3 indexes its arrays with it at the next step."""
    scalars = state["scalars"]
    pos, full, upper = scalars.get("pos"), scalars.get("full"), state["filled"]
    size = buffer.buffer_size
    if scalars.get("buffer_size", size) != size:
        raise ValueError(f"the saved buffer_size {str(scalars.get('buffer_size'))[:40]} is not the model's {size}")
    if type(pos) is not int or not 0 <= pos < size or type(full) is not bool:
        raise ValueError(f"the saved position pos={str(pos)[:40]} is not one of a buffer of size {size}")
    if type(upper) is not int or upper != (size if full else pos):
        raise ValueError(f"the saved fill {str(upper)[:40]} does not match pos={pos}, full={full}")


def _fill(buffer: ReplayBuffer, state: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
    _check_position(buffer, state)
    upper = int(state["filled"])
    for entry in state["entries"]:
        value = arrays[entry["array"]]
        attr, key = entry["attr"], entry["key"]
        target = getattr(buffer, attr) if key is None else getattr(buffer, attr)[key]
        if not isinstance(target, np.ndarray) or target.dtype != value.dtype:
            raise TypeError(f"{attr} is {getattr(target, 'dtype', type(target).__name__)}, saved {value.dtype}")
        if entry["per_entry"]:
            if value.shape[0] != upper or value.shape[1:] != target.shape[1:] or upper > target.shape[0]:
                raise ValueError(f"{attr} has the shape {target.shape}, saved {value.shape}")
            target[:upper] = value  # the rest stays zero, as SB3 allocates it
        elif value.shape == target.shape:
            target[...] = value
        else:
            raise ValueError(f"{attr} has the shape {target.shape}, saved {value.shape}")
    for attr, value in state["scalars"].items():
        if not hasattr(buffer, attr) or type(getattr(buffer, attr)) is not type(value):
            raise TypeError(f"the saved {attr}={value!r} is not a setting of this buffer")
        setattr(buffer, attr, value)
    if state.get("infos") is not None:
        for i, row in enumerate(state["infos"]):
            buffer.infos[i] = [_from_json(v) for v in row]  # type: ignore[attr-defined]


class RunCheckpoints(BaseCallback):
    """Checkpoints every ``every_frames`` frames and/or ``every_minutes`` minutes, at rollout starts.

    The first rollout start of a run always writes one, so that a run that fails early has a state
    to resume from. :meth:`request_stop` (Ctrl-C, SIGTERM) writes one at the next rollout start and stops.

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
