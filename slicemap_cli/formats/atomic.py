"""Replace output files safely: write a temporary file in the target folder, then rename.

A failed or interrupted write never leaves a half-written file under the target name, and an
existing file keeps its old content until the new one is complete. ``os.replace`` is atomic
within one file system, which is why the temporary file lives in the target's own folder.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import BinaryIO, Callable, Sequence

from .base import fail

#: Writes the whole content of one file to an open binary file object.
Filler = Callable[[BinaryIO], None]


def check_target(path: Path) -> None:
    """Refuse, before any work, a target that cannot be written: a folder, or a missing parent."""
    if path.is_dir():
        raise fail(path, "is a folder, not a file name")
    parent = path.parent
    if not parent.is_dir():
        what = "is not a folder" if parent.exists() else "does not exist"
        raise fail(path, f"cannot write: folder '{parent}' {what}")


def _umask() -> int:
    # mkstemp creates files 0600; a finished output should get the usual 0666 & ~umask.
    # os.umask can only be read by setting it, so set it straight back.
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def replace_atomically(targets: Sequence[tuple[Path, Filler]]) -> None:
    """Write every target to a temporary sibling, then rename them in order.

    Parameters
    ----------
    targets : sequence of (path, filler)
        ``filler(fp)`` writes the file's whole content. With several targets (a data file and
        its sidecar) all temporary files are complete before the first rename, so a failure
        while producing any of them leaves every target as it was.

    Raises
    ------
    FormatError
        The folder is missing or not writable, or the disk is full; naming the file. Any other
        exception from a filler propagates unchanged. In every failure case the temporary files
        are removed.
    """
    for path, _ in targets:
        check_target(path)
    mode = 0o666 & ~_umask()
    pending: list[tuple[str, Path]] = []
    current: Path = targets[0][0] if targets else Path()
    try:
        for path, filler in targets:
            current = path
            fd, temp = tempfile.mkstemp(prefix="." + path.name + ".", suffix=".tmp", dir=path.parent)
            pending.append((temp, path))
            with os.fdopen(fd, "wb") as fp:
                filler(fp)
                fp.flush()
                os.fsync(fp.fileno())
            os.chmod(temp, mode)
        for temp, path in pending:
            current = path
            os.replace(temp, path)
        pending.clear()
    except OSError as exc:
        raise fail(current, f"cannot write ({exc.strerror or exc})") from None
    finally:
        for temp, _ in pending:
            try:
                os.unlink(temp)
            except FileNotFoundError:
                pass


def write_atomically(path: Path, filler: Filler) -> Path:
    """One-file form of ``replace_atomically``; returns ``path``."""
    replace_atomically([(path, filler)])
    return path
