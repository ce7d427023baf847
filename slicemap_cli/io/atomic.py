"""Replace output files safely: write a temporary file in the target folder, then rename.

A failed or interrupted write never leaves a half-written file under the target name, and an
existing file keeps its old content until the new one is complete. ``os.replace`` is atomic
within one file system, which is why the temporary file lives in the target's own folder
(``.<name>.<random>.tmp``). Every writer of the package goes through here: the slicemap
formats, the foreign formats, the band writers of a streamed voxelization and the effects'
pictures, maps and reports.

- ``write_atomically`` / ``replace_atomically``: the whole content from a filler function,
  one file or several that must all be complete before the first rename (data and sidecar).
- ``TempFile`` / ``new_temp``: the temporary sibling itself, for writers that fill their files
  piece by piece (``stream``'s band writers) and commit or discard them at the end.
"""
from __future__ import annotations

import os
import signal
import tempfile
import threading
from pathlib import Path
from typing import BinaryIO, Callable, Iterable, Sequence, Union

from .registry import fail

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


class TempFile:
    """A temporary file beside ``target``, open for writing (and reading back) as ``fp``.

    ``finish`` makes it complete (flushed, fsynced, closed, the usual permissions); ``commit``
    renames it over the target; ``discard`` closes and removes it, and is harmless after
    either. ``OSError`` from any of them propagates: the caller names the file.
    """

    def __init__(self, target: Path) -> None:
        self.target = Path(target)
        fd, name = tempfile.mkstemp(prefix="." + self.target.name + ".", suffix=".tmp", dir=self.target.parent)
        self.name = name
        self.fp: BinaryIO = os.fdopen(fd, "w+b")

    def finish(self) -> None:
        self.fp.flush()
        os.fsync(self.fp.fileno())
        self.fp.close()
        os.chmod(self.name, 0o666 & ~_umask())

    def commit(self) -> None:
        os.replace(self.name, self.target)

    def discard(self) -> None:
        try:
            self.fp.close()
        except OSError:
            pass
        try:
            os.unlink(self.name)
        except FileNotFoundError:
            pass


def remove_temporaries(targets: Iterable[Union[str, Path]]) -> None:
    """Remove the temporary files (``.<name>.<random>.tmp``) left beside each of ``targets`` by
    a writer that was killed mid-write and so could not discard them (a worker process of
    ``voxelize --jobs`` or ``batch``). Call it only when nothing is writing those targets. One
    listing per folder, however many targets it holds."""
    by_folder: dict[Path, set[str]] = {}
    for target in targets:
        path = Path(target)
        by_folder.setdefault(path.parent, set()).add(path.name)
    for folder, names in by_folder.items():
        for temp in folder.glob(".*.tmp"):
            if temp.name[1:].rsplit(".", 2)[0] in names:  # mkstemp's random part has no dot
                temp.unlink(missing_ok=True)


def new_temp(target: Path, temps: list[TempFile]) -> TempFile:
    """A ``TempFile`` already in ``temps``: SIGINT/SIGTERM are held back between creating the
    file and recording it, so an interrupt can never leave a temporary file nobody knows about."""
    held = {signal.SIGINT, signal.SIGTERM}
    main = threading.current_thread() is threading.main_thread()
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, held) if main else None
    try:
        temp = TempFile(target)
        temps.append(temp)
    finally:
        if previous is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, previous)
    return temp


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
    temps: list[TempFile] = []
    current: Path = targets[0][0] if targets else Path()
    try:
        for path, filler in targets:
            current = path
            temp = new_temp(path, temps)
            filler(temp.fp)
            temp.finish()
        for temp in temps:
            current = temp.target
            temp.commit()
        temps.clear()
    except OSError as exc:
        raise fail(current, f"cannot write ({exc.strerror or exc})") from None
    finally:
        for temp in temps:
            temp.discard()


def write_atomically(path: Path, filler: Filler) -> Path:
    """One-file form of ``replace_atomically``; returns ``path``."""
    replace_atomically([(path, filler)])
    return path
