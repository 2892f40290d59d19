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
- ``train.json``: timing and the last attention weights, written last: it marks the run finished.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import yaml

from kgrl.errors import ConfigError, RunDirError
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
RUN_FORMAT = 1  # bumped when a run directory written before can no longer be read


class RunDir:
    """One run's directory: its paths, and reading and writing the files it holds.

    :param path: the directory (it need not exist yet).
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)

    @classmethod
    def default(cls, cfg: RunConfig) -> RunDir:
        """``runs/ENV_ALGO-METHOD_sSEED``: where ``kgrl train`` writes without ``--out``."""
        return cls(Path("runs") / f"{cfg.env}_{cfg.algo}-{cfg.method}_s{cfg.seed}")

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

        A run directory without ``kgrl.json`` predates it and has this format (1).
        """
        path = self.path / RUN_INFO
        if not path.is_file():
            return
        try:
            info = json.loads(path.read_text())
            fmt, version = info["run_format"], info.get("kgrl_version", "?")
        except (ValueError, KeyError, TypeError) as e:
            raise RunDirError(f"'{path}' is corrupt ({type(e).__name__}: {e}); restore it, or delete it") from e
        if fmt != RUN_FORMAT:
            raise RunDirError(
                f"'{self.path}' was written by kgrl {version} (run format {fmt}), which this kgrl {__version__} "
                f"(run format {RUN_FORMAT}) cannot read; use kgrl {version} for it (pip install kgrl=={version}), "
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
        self.config.write_text(yaml.safe_dump(cfg.to_dict(), sort_keys=False))
        info = {"kgrl_version": __version__, "run_format": RUN_FORMAT}
        (self.path / RUN_INFO).write_text(json.dumps(info, indent=2))

    def clear(self) -> None:
        """What ``--overwrite`` replaces: the earlier run's model, checkpoints and logs (evaluations stay)."""
        shutil.rmtree(self.checkpoints, ignore_errors=True)
        for path in (self.model, self.train_info, self.progress, self.learning_curve, self.evaluations):
            path.unlink(missing_ok=True)
        for events in self.path.glob("events.out.tfevents*"):
            events.unlink()

    # ----------------------------------------------------------------------------------- results
    def read_train_info(self) -> dict[str, Any]:
        """What ``train.json`` says (frames, seconds, the last attention weights); empty if unfinished."""
        try:
            return json.loads(self.train_info.read_text())
        except (OSError, ValueError):
            return {}

    def finish(self, info: dict[str, Any]) -> None:
        """Write ``train.json`` whole (temporary file, renamed): the last step, which marks the run finished."""
        tmp = self.train_info.with_name(TRAIN_INFO + ".tmp")
        tmp.write_text(json.dumps(info, indent=2))
        os.replace(tmp, self.train_info)

    def write_eval(self, data: dict[str, Any], stem: str) -> Path:
        """Write an evaluation as ``stem.json``, replacing one of that name."""
        path = self.eval_file(stem)
        path.write_text(json.dumps(data, indent=2))
        return path

    def add_eval(self, data: dict[str, Any], stem: str) -> Path:
        """Write an evaluation as ``stem.json``, unless a different result is there: then ``stem-2.json``,
        ... (the same result again is left as it is), so that no earlier result is replaced."""
        text = json.dumps(data, indent=2)
        for n in range(1, 10_000):
            path = self.eval_file(stem if n == 1 else f"{stem}-{n}")
            if not path.exists():
                path.write_text(text)
                return path
            if path.read_text() == text:
                return path
        raise RunDirError(f"'{self.path}' holds 10,000 evaluations named {stem}; move some elsewhere")

    def read_eval(self, stem: str = FINAL_EVAL) -> dict[str, Any] | None:
        """An evaluation written by :meth:`write_eval` or :meth:`add_eval`; None if missing or unreadable."""
        try:
            return json.loads(self.eval_file(stem).read_text())
        except (OSError, json.JSONDecodeError):
            return None


def eval_stem(result: EvalResult) -> str:
    """A file stem naming every setting that changes an evaluation's result."""
    kg = ",".join(result.knowledge) if result.knowledge else "none"
    mode = "greedy" if result.deterministic else "sampled"
    kg += "" if result.inner else "_noinner"
    stem = f"eval_{result.env}_kg-{kg}_{mode}_{len(result.returns)}ep_seed{result.seed}_goal{result.goal_scale:g}"
    return stem.replace(":", "-").replace("/", "-")


def as_run_dir(path: str | Path | RunDir) -> RunDir:
    return path if isinstance(path, RunDir) else RunDir(path)
