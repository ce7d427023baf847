"""What both file registries share: the stdio path, one-line file errors, the merged tables.

``slicemap_cli.formats`` (our slicemap files) and ``slicemap_cli.exchange`` (other tools'
formats) each keep a registry from a name to the functions that own a format's bytes. Both
name files the same way in errors (``'out.npy: message'``), both take ``-`` for stdin or
stdout, and both build their registry from small per-module dicts; that common ground is here,
so the two packages differ only in what their formats are.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Mapping, TypeVar

from ..errors import FormatError

#: The path that means stdin (reading) or stdout (writing).
STDIO = "-"

T = TypeVar("T")


def fail(where: str | os.PathLike[str], message: str) -> FormatError:
    """A one-line ``FormatError`` naming the file: ``'out.npy: message'``."""
    text = " ".join(str(message).split())  # library messages from OpenEXR/numpy can span lines
    return FormatError(f"{where}: {text}")


def read_failure(where: str | os.PathLike[str], exc: OSError) -> FormatError:
    """The error for an ``OSError`` while opening ``where`` to read: 'no such file' when it is
    missing, else 'cannot read (reason)'."""
    if isinstance(exc, FileNotFoundError):
        return fail(where, "no such file")
    return fail(where, f"cannot read ({exc.strerror or exc})")


def is_stdio(path: str | os.PathLike[str]) -> bool:
    """True for '-', the path of stdin (reading) or stdout (writing)."""
    return os.fspath(path) == STDIO


def display(path: str | os.PathLike[str], writing: bool) -> str:
    """How errors name ``path``: '<stdin>' / '<stdout>' for '-', else the path itself."""
    if is_stdio(path):
        return "<stdout>" if writing else "<stdin>"
    return os.fspath(path)


def merge(kind: str, *tables: Mapping[str, T]) -> dict[str, T]:
    """One registry, sorted by name, from the small dicts the format modules end with.

    ``kind`` names the registry in the error for a name claimed twice ("slicemap format
    'exr' registered twice"): a programming error, so a ``RuntimeError``.
    """
    merged: dict[str, T] = {}
    for table in tables:
        for name, entry in table.items():
            if name in merged:
                raise RuntimeError(f"{kind} format {name!r} registered twice")
            merged[name] = entry
    return dict(sorted(merged.items()))


#: The one flag, on every command with a '-', that lets binary data reach a terminal and a
#: terminal be read as '-'.
FORCE_TTY_FLAG = "--force-tty"

_terminal_allowed = False


def allow_terminal(allowed: bool) -> None:
    """Set by ``--force-tty``: write binary to a terminal and read '-' from one after all."""
    global _terminal_allowed
    _terminal_allowed = bool(allowed)


def _isatty(stream: object) -> bool:
    try:
        return bool(stream.isatty())  # type: ignore[attr-defined]
    except (AttributeError, ValueError, OSError):
        return False


def check_stdin() -> None:
    """Refuse at once to read '-' from a terminal: nothing was piped in, and a wait would look
    like a hang."""
    if not _terminal_allowed and _isatty(sys.stdin):
        raise fail("<stdin>", f"is a terminal, nothing is piped in: pipe a file in "
                              f"('slicemap voxelize … -o - | slicemap info -', '< file'), or pass {FORCE_TTY_FLAG}")


def check_stdout() -> None:
    """Refuse to write binary data to a terminal (it would garble it)."""
    if not _terminal_allowed and _isatty(sys.stdout):
        raise fail("<stdout>", f"is a terminal: binary data is not written to one; redirect it "
                               f"('> file', '| command'), or pass {FORCE_TTY_FLAG}")


def read_stdin() -> bytes:
    """All of standard input, as bytes; a ``FormatError`` naming '<stdin>' when it cannot be read
    or is a terminal (``check_stdin``)."""
    check_stdin()
    try:
        return sys.stdin.buffer.read()
    except (OSError, AttributeError, ValueError) as exc:
        raise fail("<stdin>", f"cannot read standard input ({exc})") from None


def write_stdout(data: bytes) -> Path:
    """Write a whole file to standard output and flush it; returns ``Path('-')``, what the
    registries' ``write`` returns for stdout. Refused on a terminal (``check_stdout``)."""
    check_stdout()
    try:
        sys.stdout.buffer.write(data)
        sys.stdout.buffer.flush()
    except (OSError, AttributeError, ValueError) as exc:
        raise fail("<stdout>", f"cannot write standard output ({exc})") from None
    return Path(STDIO)
