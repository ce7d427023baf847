"""Slicemap file formats: a registry from extension to reader and writer.

Each format module ends with a small dict ``formats = {"ext": Format(...)}``; they are merged
here (trimesh's exchange/ style). The format is picked by ``format=`` ("exr" or ".exr") or else
by the lower-cased extension of the path. The path ``-`` is stdin for reading (the format may
then be sniffed from the magic number) and stdout for writing (the format must be given); only
formats that are one self-describing stream (.exr) can use it.

    >>> from slicemap_cli import formats
    >>> formats.write(slicemap, "out.exr")
    >>> again = formats.read("out.exr")
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from ..errors import FormatError
from ..io.registry import display, fail, is_stdio, merge, read_stdin, write_stdout
from ..slicemap import Slicemap
from . import exr, npy, raw
from .base import Format

__all__ = ["Format", "FormatError", "format_for", "known", "read", "read_metadata", "registry", "write"]


#: Every format, by lower-case extension without the dot.
registry: dict[str, Format] = merge("slicemap", exr.formats, npy.formats, raw.formats)


def known() -> list[str]:
    """Extensions of every format, with the dot, sorted: ['.exr', '.npy', '.u32']."""
    return [fmt.extension for fmt in registry.values()]


def _known_text() -> str:
    return ", ".join(known())


def format_for(path: str | os.PathLike[str], format: str | None = None, *, writing: bool = False) -> Format:
    """The ``Format`` for ``path``: the one named by ``format``, else by the path's extension.

    Raises
    ------
    FormatError
        The name or extension is unknown, or ``path`` is '-' and no format is given
        (a stream has no extension; reading stdin sniffs instead, see ``read``).
    """
    where = display(path, writing)
    if format is not None:
        name = format.lower().lstrip(".")
        if name not in registry:
            raise fail(where, f"unknown slicemap format {format!r} (known: {_known_text()})")
        return registry[name]
    if is_stdio(path):
        raise fail(where, f"'-' has no extension to tell the format; pass --format (streams: {_stream_text()})")
    suffix = Path(path).suffix.lower()
    if not suffix:
        raise fail(path, f"no file extension to tell the slicemap format (known: {_known_text()}); pass --format")
    if suffix[1:] not in registry:
        raise fail(path, f"unknown slicemap format '{suffix}' (known: {_known_text()}); pass --format")
    return registry[suffix[1:]]


def _stream_text() -> str:
    return ", ".join(fmt.extension for fmt in registry.values() if fmt.read_bytes is not None)


def _stream_format(fmt: Format, where: str) -> Format:
    if fmt.read_bytes is None or fmt.write_bytes is None:
        raise fail(
            where,
            f"{fmt.extension} cannot be streamed through '-': its grid lives in a sidecar file "
            f"(streams: {_stream_text()})",
        )
    return fmt


def _not_a_directory(path: str | os.PathLike[str]) -> None:
    if os.path.isdir(path):
        raise fail(path, "is a folder, not a slicemap file")


def read(path: str | os.PathLike[str], format: str | None = None) -> Slicemap:
    """Read a slicemap file.

    Parameters
    ----------
    path : str or PathLike
        A file, or '-' for stdin.
    format : str, optional
        'exr', 'npy' or 'u32' (a leading dot is fine); default: the path's extension, or for
        stdin the magic number.

    Returns
    -------
    Slicemap
        ``words`` of shape (D/32, H, W) uint32.

    Raises
    ------
    FormatError
        One line naming the file: unknown format, missing sidecar, foreign or damaged file.
    """
    if is_stdio(path):
        data = read_stdin()
        if format is not None:
            fmt = _stream_format(format_for(path, format), "<stdin>")
        else:
            claimed = [f for f in registry.values() if f.probe(data[:16])]
            if not claimed:
                raise fail("<stdin>", f"not a slicemap stream (no known magic number; streams: {_stream_text()})")
            fmt = _stream_format(claimed[0], "<stdin>")
        assert fmt.read_bytes is not None
        try:
            return fmt.read_bytes(data, "<stdin>")
        except MemoryError:
            raise fail("<stdin>", "not enough memory to hold its words") from None
    _not_a_directory(path)
    fmt = format_for(path, format)
    try:
        return fmt.read(Path(path))
    except MemoryError:
        raise fail(path, "not enough memory to hold its words") from None


def read_metadata(path: str | os.PathLike[str], format: str | None = None) -> dict[str, Any]:
    """The metadata of a slicemap file without decoding its words.

    Returns the sidecar schema of docs/FORMAT.md ('width', 'height', 'slices', 'mode',
    'grid_to_world', 'view', 'slice_mapping', 'source', 'source_sha256', 'tool_version', 'meta').
    """
    if is_stdio(path):
        raise fail("<stdin>", "read_metadata needs a file, not '-'")
    _not_a_directory(path)
    return format_for(path, format).read_metadata(Path(path))


def write(slicemap: Slicemap, path: str | os.PathLike[str], format: str | None = None) -> Path:
    """Write a slicemap file atomically; returns the path written.

    '-' writes to stdout and needs ``format`` (a stream format: .exr). Sidecar formats write
    ``path`` and ``path.json``. An existing file is replaced; a missing folder is an error.
    """
    fmt = format_for(path, format, writing=True)
    if is_stdio(path):
        fmt = _stream_format(fmt, "<stdout>")
        assert fmt.write_bytes is not None
        return write_stdout(fmt.write_bytes(slicemap))  # whole file first: EXR's writer seeks back
    return fmt.write(slicemap, Path(path))
