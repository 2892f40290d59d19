"""The run directory: the one owner of its format.

Everything one run produced lives in one directory, and every reader and writer in kgrl goes through
:class:`RunDir`, so the file names below appear nowhere else:

- ``config.yaml``: the resolved :class:`~kgrl.experiments.config.RunConfig` (written first);
- ``kgrl.json``: the kgrl version and run-directory format that wrote it;
- ``progress.csv`` and TensorBoard events: the training log;
- ``checkpoints/``: what a killed run resumes from (:mod:`kgrl.experiments.checkpoints` owns its inside);
- ``model.zip``: the trained model, written whole;
- ``eval.json``: the evaluation after training; ``eval_*.json``: later ``kgrl eval`` runs, named after
  their settings; ``evaluations.jsonl``: the evaluation curve (``--eval-every``);
- ``learning_curve.png``, ``attention.{json,png,gif}`` (``kgrl explain``);
- ``snapshots/model_<frames>.zip`` and named evaluations and exports of ``kgrl reproduce``;
- ``train.json``: timing and the last attention weights, written last: it marks the run finished;
- ``kgrl.lock``: the lock its one writer holds (:meth:`RunDir.writing`), with that writer's pid and command.

One process writes a run directory at a time: training, resuming and a sweep's task hold an exclusive
``fcntl.flock`` on ``kgrl.lock`` for as long as they write. The kernel drops the lock when the process
ends, however it ends, so a killed run leaves no stale lock: its file stays, unlocked, and the next
writer takes it. The file is never deleted, since a lock on a deleted file would not stop a writer that
opens the file again.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import shlex
import stat
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import yaml

from kgrl.atomic import link_refusal, read_object, write_whole
from kgrl.errors import ConfigError, RunDirError, RunDirInUseError
from kgrl.evaluation import EvalResult
from kgrl.experiments.config import RunConfig
from kgrl.knowledge.learned import ARTIFACT_SUFFIX
from kgrl.version import __version__

CONFIG = "config.yaml"
RUN_INFO = "kgrl.json"
TRAIN_INFO = "train.json"
MODEL = "model.zip"
FINAL_EVAL = "eval"  # the stem of eval.json, the evaluation `kgrl train` runs
PROGRESS = "progress.csv"
EVALUATIONS = "evaluations.jsonl"
LEARNING_CURVE = "learning_curve.png"
CHECKPOINTS = "checkpoints"
SNAPSHOTS = "snapshots"
ATTENTION = "attention"  # attention.json, attention.png, attention.gif
LOCK = "kgrl.lock"
# Bumped when a run directory written now cannot be read by a kgrl before: 2 groups config.yaml's settings.
RUN_FORMAT = 2
READ_FORMATS = (1, 2)  # what this kgrl reads: format 1's config.yaml is flat, and its settings are read as such


class RunDir:
    """One run's directory: its paths, and reading and writing the files it holds.

    :param path: the directory (it need not exist yet).
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)

    @classmethod
    def default(cls, cfg: RunConfig) -> RunDir:
        """Where ``kgrl train`` writes without ``--out``: ``runs/ENV_ALGO-METHOD_sSEED``, then ``_PROFILE`` for a
        profile other than kgrl, ``_k-NAMES`` for a knowledge set other than the preset's and ``_r-NAMES`` for
        regulations (``kgrl.experiments.run_name``), so that runs of different settings do not share a directory."""
        from kgrl.experiments.run_name import default_suffix

        return cls(Path("runs") / f"{cfg.env}_{cfg.algo}-{cfg.method}_s{cfg.seed}{default_suffix(cfg)}")

    def __fspath__(self) -> str:
        return str(self.path)

    def __str__(self) -> str:
        return str(self.path)

    def __repr__(self) -> str:
        return f"RunDir({str(self.path)!r})"

    # ------------------------------------------------------------------------------------ paths
    @property
    def config(self) -> Path:
        return self.path / CONFIG

    @property
    def model(self) -> Path:
        return self.path / MODEL

    @property
    def train_info(self) -> Path:
        return self.path / TRAIN_INFO

    @property
    def progress(self) -> Path:
        return self.path / PROGRESS

    @property
    def evaluations(self) -> Path:
        return self.path / EVALUATIONS

    @property
    def learning_curve(self) -> Path:
        return self.path / LEARNING_CURVE

    @property
    def checkpoints(self) -> Path:
        return self.path / CHECKPOINTS

    @property
    def final_eval(self) -> Path:
        return self.eval_file(FINAL_EVAL)

    def attention(self, suffix: str) -> Path:
        """``attention.json``, ``attention.png`` or ``attention.gif`` (``suffix`` without the dot)."""
        return self.path / f"{ATTENTION}.{suffix}"

    def eval_file(self, stem: str) -> Path:
        """An evaluation written under a name of its caller's (``kgrl reproduce`` names them by key)."""
        return self.path / f"{stem}.json"

    def snapshot(self, frames: int) -> Path:
        """The model as it was once training passed ``frames`` (``kgrl reproduce``'s snapshots)."""
        return self.path / SNAPSHOTS / f"model_{frames}.zip"

    def export_file(self, name: str) -> Path:
        """The run's agent exported as knowledge named ``name``, kept in the run directory."""
        return self.path / f"{name}{ARTIFACT_SUFFIX}"

    @property
    def lock_file(self) -> Path:
        return self.path / LOCK

    @contextlib.contextmanager
    def writing(self) -> Iterator[None]:
        """The run directory's lock, held while the block writes it (``with run.writing(): ...``).

        :raises RunDirInUseError: if another process writes it; the message names its pid and command.
        :raises RunDirError: if the lock or an output in the directory is a symbolic link (see :meth:`check_links`).
        """
        with exclusive(self.path, "run directory"):
            self.check_links()
            yield

    def check_links(self) -> None:
        """Raise :class:`RunDirError` if an entry of the directory, or of its ``checkpoints/``, is a symbolic link.

        A writer would write through it, into whatever file it points to (a planted ``eval.json`` pointing at
        a user's file). The directory's own path may be a link: the user chose it.
        """
        for folder in (self.path, self.checkpoints):
            if not folder.is_dir() or folder.is_symlink():
                continue
            for entry in os.scandir(folder):
                if entry.is_symlink():
                    raise RunDirError(link_refusal(Path(entry.path)))

    # ----------------------------------------------------------------------------------- status
    def is_finished(self) -> bool:
        """A run is finished once its ``train.json`` is written (the last step of training)."""
        return self.model.is_file() and self.train_info.is_file()

    def check_readable(self) -> None:
        """Raise :class:`RunDirError` unless this is a kgrl run directory this kgrl can read."""
        if not self.path.is_dir():
            raise RunDirError(f"run directory '{self.path}' does not exist; pass a directory written by `kgrl train`")
        if not self.config.is_file():
            raise RunDirError(f"'{self.path}' has no {CONFIG}: it is not a kgrl run directory (or it is incomplete)")
        self.check_format()

    def check_format(self) -> None:
        """Raise :class:`RunDirError` if another kgrl wrote the run in a format this one cannot read.

        A run directory without ``kgrl.json`` predates it and has format 1.
        """
        path = self.path / RUN_INFO
        if not path.is_file():
            return
        try:
            info = json.loads(path.read_text())
            fmt, version = info["run_format"], info.get("kgrl_version", "?")
        except (ValueError, KeyError, TypeError) as e:
            raise RunDirError(f"'{path}' is corrupt ({type(e).__name__}: {e}); restore it, or delete it") from e
        if fmt not in READ_FORMATS:
            raise RunDirError(
                f"'{self.path}' was written by kgrl {version} (run format {fmt}), which this kgrl {__version__} "
                f"(run formats {', '.join(map(str, READ_FORMATS))}) cannot read; use kgrl {version} for it "
                f"(pip install kgrl=={version}), "
                "or train it again"
            )

    # ---------------------------------------------------------------------------------- config
    def read_config(self) -> RunConfig:
        """The run's configuration, after checking that this kgrl can read the run."""
        self.check_readable()
        data = self._read_config_data()
        try:
            return RunConfig.from_dict(data, where=str(self.config))
        except ConfigError as e:
            raise RunDirError(str(e)) from e

    def saved_config(self) -> RunConfig | None:
        """The configuration a run in this directory was started with, or None if none was started here."""
        if not self.config.is_file():
            return None
        return RunConfig.from_dict(self._read_config_data(), where=str(self.config))

    def _read_config_data(self) -> dict[str, Any]:
        try:
            data = yaml.safe_load(self.config.read_text())
        except yaml.YAMLError as e:
            raise RunDirError(f"'{self.config}' is corrupt ({e}); retrain or restore it") from e
        if not isinstance(data, dict):
            raise RunDirError(f"'{self.config}' is corrupt: expected a mapping; retrain or restore it")
        return data

    def start(self, cfg: RunConfig) -> None:
        """Create the directory and write what a new run writes before it trains: its config and format."""
        self.path.mkdir(parents=True, exist_ok=True)
        write_whole(self.config, yaml.safe_dump(cfg.to_dict(), sort_keys=False))
        info = {"kgrl_version": __version__, "run_format": RUN_FORMAT}
        write_whole(self.path / RUN_INFO, json.dumps(info, indent=2))

    def clear(self) -> None:
        """What ``--overwrite`` replaces: the earlier run's model and logs (evaluations stay). Its checkpoints
        are :mod:`kgrl.experiments.checkpoints`'s to clear (it keeps those it set aside)."""
        for path in (self.model, self.train_info, self.progress, self.learning_curve, self.evaluations):
            path.unlink(missing_ok=True)
        for events in self.path.glob("events.out.tfevents*"):
            events.unlink()

    # ----------------------------------------------------------------------------------- results
    def read_train_info(self) -> dict[str, Any]:
        """What ``train.json`` says (frames, seconds, the last attention weights); empty if unfinished."""
        return read_object(self.train_info) or {}

    def finish(self, info: dict[str, Any]) -> None:
        """Write ``train.json`` whole (temporary file, renamed): the last step, which marks the run finished."""
        write_whole(self.train_info, json.dumps(info, indent=2))

    def write_eval(self, data: dict[str, Any], stem: str) -> Path:
        """Write an evaluation as ``stem.json``, replacing one of that name."""
        path = self.eval_file(stem)
        write_whole(path, json.dumps(data, indent=2))
        return path

    def add_eval(self, data: dict[str, Any], stem: str) -> Path:
        """Write an evaluation as ``stem.json``, unless a different result is there: then ``stem-2.json``,
        ... (the same result again is left as it is), so that no earlier result is replaced."""
        text = json.dumps(data, indent=2)
        for n in range(1, 10_000):
            path = self.eval_file(stem if n == 1 else f"{stem}-{n}")
            if path.is_symlink():
                raise RunDirError(link_refusal(path))
            if not path.exists():
                write_whole(path, text)
                return path
            if path.read_text() == text:
                return path
        raise RunDirError(f"'{self.path}' holds 10,000 evaluations named {stem}; move some elsewhere")

    def read_eval(self, stem: str = FINAL_EVAL) -> dict[str, Any] | None:
        """An evaluation written by :meth:`write_eval` or :meth:`add_eval`; None if missing or unreadable."""
        return read_object(self.eval_file(stem))


# The locks this process holds, by directory: a sweep's task holds its run's lock and trains inside it.
_HELD: set[Path] = set()


def this_command() -> str:
    """The command line of this process, as a user typed it (``kgrl ...`` for the CLI)."""
    argv = list(sys.argv)
    if argv and Path(argv[0]).name in ("kgrl", "cli.py"):
        return shlex.join(["kgrl", *argv[1:]])
    return shlex.join([Path(sys.executable).name, *argv])


@contextlib.contextmanager
def exclusive(path: Path, what: str) -> Iterator[None]:
    """Hold the lock of directory ``path`` (created if needed) while the block runs.

    This process may take it again inside the block: the inner ``with`` holds what the outer one holds.

    :param what: the directory's kind in the message (``run directory``, ``sweep directory``).
    :raises RunDirInUseError: if another process holds it: one line naming that process's pid and command.
    """
    key = path.resolve()
    if key in _HELD:
        yield
        return
    path.mkdir(parents=True, exist_ok=True)
    lock = path / LOCK
    try:
        # O_NOFOLLOW: a symlink planted as the lock would have its target truncated below.
        fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW | os.O_NONBLOCK, 0o644)
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise RunDirError(link_refusal(lock)) from None
        raise
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode) or info.st_nlink != 1:  # a hard link shares its inode's bytes
            raise RunDirError(
                f"'{lock}' is not a plain file of its own ({'a hard link' if info.st_nlink != 1 else 'not a file'}); "
                "kgrl truncates its lock file: remove it, then run this again"
            )
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = _holder(os.pread(fd, 4096, 0))
        os.close(fd)
        raise RunDirInUseError(
            f"{what} '{path}' is being written by another process ({holder}); wait for it to end, or stop it, "
            "then run this again"
        ) from None
    except BaseException:
        os.close(fd)
        raise
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps({"pid": os.getpid(), "command": this_command()}).encode(), 0)
        _HELD.add(key)
        yield
    finally:
        _HELD.discard(key)
        with contextlib.suppress(OSError):
            os.ftruncate(fd, 0)  # the holder's name goes with it; the file stays (see the module's docstring)
        os.close(fd)  # releases the lock


def _holder(text: bytes) -> str:
    try:
        info = json.loads(text.decode())
        return f"pid {int(info['pid'])}: {info['command']}"
    except (ValueError, KeyError, TypeError, UnicodeDecodeError):
        return "a process that has not written its pid yet"


def eval_stem(result: EvalResult) -> str:
    """A file stem naming every setting that changes an evaluation's result."""
    kg = ",".join(result.knowledge) if result.knowledge else "none"
    mode = "greedy" if result.deterministic else "sampled"
    kg += "" if result.inner else "_noinner"
    stem = f"eval_{result.env}_kg-{kg}_{mode}_{len(result.returns)}ep_seed{result.seed}_goal{result.goal_scale:g}"
    return stem.replace(":", "-").replace("/", "-")


def as_run_dir(path: str | Path | RunDir) -> RunDir:
    return path if isinstance(path, RunDir) else RunDir(path)
