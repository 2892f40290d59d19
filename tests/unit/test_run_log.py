"""progress.csv, read in one place (kgrl.experiments.run_log)."""

from __future__ import annotations

from pathlib import Path

import pytest

from kgrl.errors import CheckpointError
from kgrl.experiments.run_log import frames_logged, read_rows


def test_frames_logged_is_the_last_rows_frame_count(tmp_path: Path):
    path = tmp_path / "progress.csv"
    rows = "".join(f"{i * 0.5},{i * 128}\n" for i in range(1, 400))  # longer than the 4 KiB read from its end
    path.write_text("rollout/ep_rew_mean,time/total_timesteps\n" + rows)
    assert frames_logged(path) == 399 * 128


@pytest.mark.parametrize("text", [None, "", "rollout/ep_rew_mean,time/total_timesteps\n", "a,b\n1,2\n"])
def test_frames_logged_is_0_before_a_row_with_frames(tmp_path: Path, text: str | None):
    path = tmp_path / "progress.csv"
    if text is not None:
        path.write_text(text)
    assert frames_logged(path) == 0


def test_read_rows_keeps_the_header_and_the_first_rows_as_written(tmp_path: Path):
    path = tmp_path / "progress.csv"
    path.write_text("a,b\n1,2\n3,4\n5,6")
    assert read_rows(path, 2) == (["a", "b"], ["1,2\n", "3,4\n"])
    with pytest.raises(CheckpointError, match="has 3 rows, but the checkpoint says 4"):
        read_rows(path, 4)
