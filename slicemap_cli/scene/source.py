"""A scene file's bytes and their SHA-256, before any parser (or numpy) is imported.

``SceneAhead`` reads the file here while the command's own imports run (numpy's 0.1 s): the read
and the hash let go of the GIL, so they cost the start-up nothing on a second core. ``load``
reads through the same function, so the checks and their messages are the same either way.
"""
from __future__ import annotations

import hashlib
from collections.abc import Callable
from pathlib import Path

from .extensions import EXTENSIONS
from .messages import fail


def read_source(path: Path) -> bytes:
    """The file's bytes, after the checks that need no parsing."""
    try:
        if not path.exists():
            raise fail(path, "file not found")
        if path.is_dir():
            raise fail(path, "is a folder, not a scene file")
    except OSError as exc:  # e.g. a parent folder without search permission
        raise fail(path, f"cannot access ({exc.strerror or exc})") from None
    ext = path.suffix.lower()
    if ext not in EXTENSIONS:
        known = ", ".join(sorted(EXTENSIONS))
        raise fail(path, f"unknown scene format '{ext or path.name}' (known: {known})")
    try:
        return path.read_bytes()
    except PermissionError:
        raise fail(path, "permission denied") from None
    except OSError as exc:
        raise fail(path, f"cannot read ({exc.strerror or exc})") from None


def sha256_beside(data: bytes) -> Callable[[], str]:
    """The file's SHA-256, hashed on another thread while the parser runs (hashlib lets go of
    the GIL for large buffers: 15-20 ms of a 9 MB scan off the critical path); call the result
    for the hex digest."""
    if len(data) < 1 << 20:
        value = hashlib.sha256(data).hexdigest()
        return lambda: value
    import threading

    box: list[str] = []
    worker = threading.Thread(target=lambda: box.append(hashlib.sha256(data).hexdigest()), daemon=True)
    worker.start()

    def result() -> str:
        worker.join()
        return box[0]

    return result
