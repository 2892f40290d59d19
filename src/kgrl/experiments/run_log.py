"""A run's log, ``progress.csv`` and TensorBoard events in the run directory, continued across resumes.

SB3's CSV writer truncates its file when it opens it; a resumed run instead keeps the rows written up
to its checkpoint and appends after them, so the file has no duplicated and no missing row. The
TensorBoard writer of a resumed run marks the events logged after the checkpoint's step as purged (the
killed run's last rows, which the resumed run logs again): TensorBoard hides them, but they stay in the
killed run's event file, so a tool that reads raw event files sees those steps twice. ``progress.csv``
is the log without duplicates.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Any

from stable_baselines3.common.logger import CSVOutputFormat, Logger, TensorBoardOutputFormat

from kgrl.atomic import write_whole
from kgrl.errors import CheckpointError
from kgrl.experiments.run_dir import RunDir


class CountingCSVOutputFormat(CSVOutputFormat):
    """SB3's CSV writer that counts its rows, and that can continue a file from its first ``rows`` rows.

    :param rows: None for a new file; else keep the header and this many data rows of the existing file
        (rewritten atomically first), and append after them.
    """

    def __init__(self, filename: str | Path, rows: int | None = None):
        filename = str(filename)
        if rows is None:
            super().__init__(filename)
            self.rows = 0
            return
        keys, kept = read_rows(Path(filename), rows)
        write_whole(Path(filename), (",".join(keys) + "\n" + "".join(kept)) if keys else "")
        self.file = open(filename, "r+")  # noqa: SIM115 (SB3's writer keeps its file open)
        self.file.seek(0, os.SEEK_END)
        self.keys = keys
        self.separator = ","
        self.quotechar = '"'
        self.rows = len(kept)

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, tuple[str, ...]], step: int = 0) -> None:
        super().write(key_values, key_excluded, step)
        self.rows += 1


FRAMES = "time/total_timesteps"  # SB3's column of the frame count (OffPolicyAlgorithm/OnPolicyAlgorithm.dump_logs)


def read_rows(path: Path, rows: int) -> tuple[list[str], list[str]]:
    """The header keys and the first ``rows`` data lines (as written) of a CSV log."""
    if not path.is_file():
        if rows == 0:
            return [], []
        raise CheckpointError(f"'{path}' is missing, but the checkpoint says {rows} rows were logged; restore it")
    with open(path, newline="") as f:
        lines = f.readlines()
    if not lines:
        return [], []
    keys = next(csv.reader([lines[0]]))
    data = [line if line.endswith("\n") else line + "\n" for line in lines[1 : rows + 1]]
    if len(data) < rows:
        raise CheckpointError(
            f"'{path}' has {len(data)} rows, but the checkpoint says {rows} were logged; restore the file"
        )
    return keys, data


def frames_logged(path: Path) -> int:
    """The newest frame count in a CSV log (0 before its first row, or where it cannot be read).

    Reads the header and the file's last 4 KiB only: a sweep asks this of every running cell every
    few seconds, and a long run's log is large.
    """
    try:
        with path.open("rb") as f:
            header = f.readline().decode().strip().split(",")
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 4096))
            last = f.read().decode(errors="replace").strip().splitlines()[-1].split(",")
        value = last[header.index(FRAMES)]
        return int(float(value)) if value else 0
    except (OSError, ValueError, IndexError):
        return 0


class PurgingTensorBoardOutputFormat(TensorBoardOutputFormat):
    """SB3's TensorBoard writer that hides the events at steps ``>= purge_step`` of earlier writers."""

    def __init__(self, folder: str | Path, purge_step: int | None = None):
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(log_dir=str(folder), purge_step=purge_step)
        self._is_closed = False


def run_logger(run_dir: RunDir, resume_rows: int | None = None, resume_step: int | None = None) -> Logger:
    """The logger of a run: ``progress.csv`` and TensorBoard events in its directory.

    :param resume_rows: continue ``progress.csv`` after this many rows (None: a new log).
    :param resume_step: the checkpoint's step; TensorBoard events after it are purged.
    """
    csv_format = CountingCSVOutputFormat(run_dir.progress, resume_rows)
    purge = None if resume_step is None else resume_step + 1  # the row at the checkpoint's own step stays
    return Logger(str(run_dir.path), [csv_format, PurgingTensorBoardOutputFormat(run_dir.path, purge)])


def csv_rows(logger: Logger) -> int:
    """Rows the logger's CSV writer has written (0 without one)."""
    return next((f.rows for f in logger.output_formats if isinstance(f, CountingCSVOutputFormat)), 0)
