"""OFF scenes (Object File Format, as ModelNet ships), read straight into numpy (no trimesh).

The file is ``OFF`` (also ``COFF``, ``NOFF``, ``CNOFF``: per-vertex colours or normals after
x y z, ignored), then ``V F E`` counts, V vertex lines and F face lines ``n i1 ... in`` (a
colour may follow the indices; ignored). ``#`` starts a comment. Polygons are split into fans
(i1, ik, ik+1). The counts are checked against the lines the file has before anything is
allocated, so a header claiming a billion vertices fails at once. ``OFF BINARY`` is refused by
name. One object, named after the file.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .messages import fail
from .model import DEFAULT_MATERIAL, Instance
from .stl import numbers

_KEYWORDS = {b"OFF", b"COFF", b"NOFF", b"CNOFF", b"STOFF", b"STCOFF", b"STNOFF"}


def off_instances(path: Path, data: bytes) -> list[Instance]:
    """The OFF's mesh, named after the file."""
    if b"#" in data:
        data = b"\n".join(line.split(b"#", 1)[0] for line in data.splitlines())
    lines = [line for line in data.splitlines() if not line.isspace() and line]
    if not lines:
        raise fail(path, "malformed OFF: the file is empty")
    head = lines[0].split()
    if head[0].upper() not in _KEYWORDS:
        raise fail(path, f"malformed OFF: it starts with '{head[0][:20].decode('ascii', 'replace')}', not OFF")
    if len(head) > 1 and head[1].upper() == b"BINARY":
        raise fail(path, "binary OFF is not supported (convert it to ASCII OFF, STL or PLY)")
    counts, body = (head[1:], lines[1:]) if len(head) > 1 else (lines[1].split() if len(lines) > 1 else [], lines[2:])
    try:
        n_vertices, n_faces = int(counts[0]), int(counts[1])
    except (IndexError, ValueError):
        raise fail(path, "malformed OFF: no 'V F E' counts after the keyword") from None
    if n_vertices < 0 or n_faces < 0 or n_vertices + n_faces > len(body):
        raise fail(path, f"malformed OFF: the header claims {n_vertices} vertices and {n_faces} faces but "
                         f"the file has {len(body)} lines after it")
    vertices = _vertices(path, body[:n_vertices])
    faces = _faces(path, body[n_vertices:n_vertices + n_faces], n_vertices)
    return [Instance(path.stem, np.eye(4), vertices, faces, DEFAULT_MATERIAL)]


def _vertices(path: Path, lines: list[bytes]) -> np.ndarray:
    words = b" ".join(lines).split()
    values = numbers(words, float) if len(words) == 3 * len(lines) else None
    if values is not None:  # x y z on every line, the common case: numpy's parser
        return values.reshape(-1, 3)
    for i, line in enumerate(lines):  # extra columns (COFF, NOFF), or a bad line to name
        if not _numbers(line.split()[:3], 3, float):
            raise fail(path, f"malformed OFF: vertex {i} is not three numbers")
    return np.array([line.split()[:3] for line in lines], dtype=np.float64).reshape(-1, 3)


def _faces(path: Path, lines: list[bytes], n_vertices: int) -> np.ndarray:
    words = b" ".join(lines).split()
    table = numbers(words, int) if len(words) == 4 * len(lines) else None
    if table is not None and np.all(table[::4] == 3):  # '3 i j k' on every line: vectorised
        return np.ascontiguousarray(table.reshape(-1, 4)[:, 1:])
    tokens = [line.split() for line in lines]
    out: list[list[int]] = []
    for i, t in enumerate(tokens):
        if not _numbers(t[:1], 1, int) or int(t[0]) < 0 or not _numbers(t[1:1 + int(t[0])], int(t[0]), int):
            raise fail(path, f"malformed OFF: face {i} is not 'n i1 ... in'")
        corners = [int(x) for x in t[1:1 + int(t[0])]]
        out.extend([corners[0], corners[k], corners[k + 1]] for k in range(1, len(corners) - 1))
    return np.array(out, dtype=np.int64).reshape(-1, 3)


def _numbers(words: list[bytes], count: int, kind: type) -> bool:
    if len(words) != count:
        return False
    try:
        [kind(w) for w in words]
    except ValueError:
        return False
    return True
