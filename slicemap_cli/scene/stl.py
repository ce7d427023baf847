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
_VERTEX = re.compile(rb"vertex[ \t]+(\S+)[ \t]+(\S+)[ \t]+(\S+)")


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
    starts = [m for m in _SOLID.finditer(data)] or [None]
    instances = []
    for i, match in enumerate(starts):
        begin = match.end() if match is not None else 0
        end = starts[i + 1].start() if i + 1 < len(starts) else len(data)
        block = data[begin:end]
        name = match.group(1).strip().decode("utf-8", "replace") if match is not None else ""
        corners = _VERTEX.findall(block)
        facets = len(re.findall(rb"\bendloop\b", block))
        if len(corners) != 3 * facets:
            raise fail(path, f"malformed STL: solid '{name or path.stem}' has {facets} facet loops but "
                             f"{len(corners)} vertices (3 per facet)")
        try:
            points = np.array(corners, dtype=np.float64).reshape(-1, 3) if corners else np.zeros((0, 3))
        except ValueError:
            bad = next(c for c in corners if not _is_number_triple(c))
            shown = b" ".join(bad).decode("ascii", "replace")[:60]
            raise fail(path, f"malformed STL: vertex '{shown}' is not three numbers") from None
        instances.append(_instance(name or path.stem, points))
    return instances


def _is_number_triple(corner: tuple[bytes, ...]) -> bool:
    try:
        [float(x) for x in corner]
    except ValueError:
        return False
    return True


def _instance(name: str, corners: np.ndarray) -> Instance:
    vertices = np.asarray(corners, dtype=np.float64)
    faces = np.arange(len(vertices), dtype=np.int64).reshape(-1, 3)
    return Instance(name, np.eye(4), vertices, faces, DEFAULT_MATERIAL)
