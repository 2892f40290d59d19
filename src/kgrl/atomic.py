"""Writing a file whole and never through a symbolic link: the one way kgrl writes what a kill must not cut.
And reading back the JSON objects so written, where a missing or damaged file means "not there yet".

A file is written to a new temporary file beside it, flushed to disk, then renamed into place, so that a
kill leaves the old file or the new one, never half of one (the rule SQLite and Git follow). The
temporary file is created with ``O_EXCL | O_NOFOLLOW``: it is a new file of kgrl's, not one opened
through a link planted under its name. What to write is bytes, text, or a function that writes to a
binary file object (SB3's ``model.save``, ``numpy.savez``, ``torch.save`` and ``pickle.dump`` all take one).
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO, TypeAlias

from kgrl.errors import RunDirError

Content: TypeAlias = "str | bytes | Callable[[BinaryIO], object]"  # what to write, or a function that writes it


def link_refusal(path: Path) -> str:
    """The one line that refuses to write ``path``, a symbolic link."""
    return (
        f"'{path}' is a symbolic link; kgrl does not write through links (it would change the file the link "
        "points to): remove the link, then run this again"
    )


def write_new(path: Path, content: Content) -> None:
    """Create ``path`` (it must not exist: ``O_EXCL | O_NOFOLLOW``), write ``content`` and flush it to disk.

    For a file inside a folder of kgrl's own that is renamed into place whole (a checkpoint's); elsewhere
    :func:`write_whole`.
    """
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
    try:
        # A writer may close the file it is given (SB3's save closes it on leaving its `with`): it gets a
        # duplicate of the descriptor, and this one stays open for the fsync.
        with os.fdopen(os.dup(fd), "wb") as f:
            if callable(content):
                content(f)
            else:
                f.write(content.encode() if isinstance(content, str) else content)
        os.fsync(fd)
    finally:
        os.close(fd)


def write_whole(path: Path, content: Content) -> None:
    """Write ``path`` whole (see the module's docstring), replacing the file there.

    :raises RunDirError: if ``path`` is a symbolic link.
    """
    path = Path(path)
    if path.is_symlink():
        raise RunDirError(link_refusal(path))
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with contextlib.suppress(FileNotFoundError):
        os.unlink(tmp)  # a leftover of a killed writer with this pid; unlink removes a link, not its target
    try:
        write_new(tmp, content)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def fsync_dir(path: Path) -> None:
    """Flush a folder's entries to disk: after a rename in it, so that the rename outlives a power cut."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def read_object(path: Path) -> dict[str, Any] | None:
    """The JSON object in ``path``; None if the file is missing, unreadable, not JSON, or not an object.

    For the files whose absence only means "not finished" (an evaluation, a sweep's record): a reader
    that must tell a damaged file from a missing one (a run's format, a checkpoint's manifest) reads it
    itself and says which.
    """
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    return data if isinstance(data, dict) else None
