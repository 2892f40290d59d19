"""kgrl.atomic: files written whole, never through a link."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from kgrl.atomic import read_object, write_new, write_whole
from kgrl.errors import RunDirError


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


@pytest.mark.parametrize("content", ["text ✓\n", b"\x00bytes", lambda f: f.write(b"from a writer")])
def test_write_whole_replaces_the_file_and_leaves_no_temporary_one(tmp_path: Path, content):
    path = tmp_path / "out.json"
    path.write_text("old")
    write_whole(path, content)
    expected = content.encode() if isinstance(content, str) else content if isinstance(content, bytes) else None
    assert path.read_bytes() == (expected if expected is not None else b"from a writer")
    assert _leftovers(tmp_path) == []


def test_a_writer_that_closes_its_file_still_writes_it_whole(tmp_path: Path):
    # SB3's save closes the file it is given (save_util.open_path in a `with`); numpy's savez does not.
    def closing(f):
        with f:
            np.savez(f, a=np.arange(3))

    write_whole(tmp_path / "a.npz", closing)
    with np.load(tmp_path / "a.npz") as data:
        assert data["a"].tolist() == [0, 1, 2]


def test_a_writer_that_fails_leaves_the_old_file_and_no_temporary_one(tmp_path: Path):
    path = tmp_path / "model.zip"
    path.write_bytes(b"old")

    def failing(f):
        f.write(b"half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        write_whole(path, failing)
    assert path.read_bytes() == b"old"
    assert _leftovers(tmp_path) == []


def test_a_link_at_the_path_is_refused_and_its_target_untouched(tmp_path: Path):
    target = tmp_path / "precious"
    target.write_text("keep")
    (tmp_path / "eval.json").symlink_to(target)
    with pytest.raises(RunDirError, match="symbolic link"):
        write_whole(tmp_path / "eval.json", "{}")
    assert target.read_text() == "keep"


def test_a_link_planted_at_the_temporary_name_is_removed_not_written_through(tmp_path: Path):
    target = tmp_path / "precious"
    target.write_text("keep")
    (tmp_path / f".eval.json.{os.getpid()}.tmp").symlink_to(target)
    write_whole(tmp_path / "eval.json", "{}")
    assert target.read_text() == "keep"
    assert (tmp_path / "eval.json").read_text() == "{}" and not (tmp_path / "eval.json").is_symlink()


@pytest.mark.parametrize("planted", ["file", "link"])
def test_write_new_creates_only_a_new_file(tmp_path: Path, planted: str):
    target = tmp_path / "precious"
    target.write_text("keep")
    path = tmp_path / "manifest.json"
    if planted == "file":
        path.write_text("there")
    else:
        path.symlink_to(target)
    with pytest.raises(FileExistsError):
        write_new(path, "{}")
    assert target.read_text() == "keep"


def test_read_object_is_the_object_or_none_for_anything_else(tmp_path):
    path = tmp_path / "eval.json"
    assert read_object(path) is None  # missing
    for text in ('{"mean_return": 0.5, "returns": [1, 0]}', "[1, 2]", '{"cut', "\udcff"):
        path.write_bytes(text.encode("utf-8", "surrogateescape"))
        expected = {"mean_return": 0.5, "returns": [1, 0]} if text.startswith('{"mean') else None
        assert read_object(path) == expected, text
    (tmp_path / "folder.json").mkdir()
    assert read_object(tmp_path / "folder.json") is None
