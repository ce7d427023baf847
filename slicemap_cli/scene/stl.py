"""STL scenes, binary and ASCII, read straight into numpy (no trimesh).

Binary STL is an 80-byte header, a little-endian uint32 triangle count, then 50 bytes per
triangle (normal, three corners as float32, a uint16 attribute). A file whose size is exactly
84 + 50 x count is binary even when its header starts with ``solid`` (many exporters write that);
any other file must be ASCII (``solid NAME`` ... ``facet normal`` ... ``outer loop`` + three
``vertex x y z`` ... ``endsolid``), or it is refused, naming the count the header claims beside
the bytes that are there. Nothing is allocated before the size check.

Every corner is its own vertex (STL shares none), as trimesh loads STL without processing: the
watertight check merges coincident corners itself. One object per ``solid`` of an ASCII file,
named after it (else after the file); a binary file is one object named after the file.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .messages import fail
from .model import DEFAULT_MATERIAL, Instance

_BINARY_ROW = np.dtype([("normal", "<f4", (3,)), ("corners", "<f4", (3, 3)), ("attribute", "<u2")])
_SOLID = re.compile(rb"^[ \t]*solid[ \t]*([^\r\n]*)$", re.M)


def stl_instances(path: Path, data: bytes) -> list[Instance]:
    """The STL's triangles: one Instance per ASCII ``solid``, or one for a binary file."""
    if len(data) >= 84:
        count = int(np.frombuffer(data, dtype="<u4", count=1, offset=80)[0])
        if 84 + 50 * count == len(data):
            rows = np.frombuffer(data, dtype=_BINARY_ROW, count=count, offset=84)
            return [_instance(path.stem, rows["corners"].reshape(-1, 3))]
    if not data.lstrip()[:5].lower() == b"solid":
        if len(data) < 84:
            raise fail(path, f"malformed STL: {len(data)} bytes, shorter than a binary STL header (84) "
                             "and not ASCII ('solid ...')")
        raise fail(path, f"malformed STL: the binary header claims {count} triangles "
                         f"({84 + 50 * count} bytes) but the file has {len(data)} bytes, and it is not ASCII")
    return _ascii(path, data)


def _ascii(path: Path, data: bytes) -> list[Instance]:
    starts = [m for m in _SOLID.finditer(data)] if data.count(b"endsolid") > 1 else [_SOLID.search(data)]
    instances = []
    for i, match in enumerate(starts):
        begin = match.end() if match is not None else 0
        end = starts[i + 1].start() if i + 1 < len(starts) else len(data)
        block = data[begin:end]
        name = match.group(1).strip().decode("utf-8", "replace") if match is not None else ""
        # what follows each 'vertex' up to the end of its line: three numbers
        corners = [piece.split(b"\n", 1)[0] for piece in block.split(b"vertex")[1:]]
        facets = block.count(b"endloop")
        if len(corners) != 3 * facets:
            raise fail(path, f"malformed STL: solid '{name or path.stem}' has {facets} facet loops but "
                             f"{len(corners)} vertices (3 per facet)")
        words = b" ".join(corners).split()
        points = numbers(words, float) if len(words) == 3 * len(corners) else None
        if points is None:
            bad = next(c for c in corners if len(c.split()) != 3 or numbers(c.split(), float) is None)
            shown = bad.strip().decode("ascii", "replace")[:60]
            raise fail(path, f"malformed STL: vertex '{shown}' is not three numbers")
        instances.append(_instance(name or path.stem, points.reshape(-1, 3)))
    return instances


def numbers(words: list[bytes], kind: type) -> np.ndarray | None:
    """``words`` as float64 (``kind`` float) or int64 (int) numbers, or None when one is not."""
    if not words:
        return np.zeros(0, dtype=np.float64 if kind is float else np.int64)
    try:  # numpy's own conversion of a bytes array: several times faster than float() per word
        return np.array(words).astype(np.float64 if kind is float else np.int64)
    except (ValueError, OverflowError):
        return None


def _instance(name: str, corners: np.ndarray) -> Instance:
    vertices = np.asarray(corners, dtype=np.float64)
    faces = np.arange(len(vertices), dtype=np.int64).reshape(-1, 3)
    return Instance(name, np.eye(4), vertices, faces, DEFAULT_MATERIAL)
