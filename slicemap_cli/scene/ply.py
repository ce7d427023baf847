"""PLY scenes: one mesh, named after the file, with the default material.

Binary PLY files of triangles (the common case: scanned meshes, exports) are read straight into
numpy, which takes milliseconds and spares importing trimesh; anything else (ASCII, polygons,
list properties besides the faces, a malformed file) goes through trimesh's reader, which knows
every corner of the format and words the errors.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .messages import fail, short_error
from .model import DEFAULT_MATERIAL, Instance

#: PLY scalar type names (both spellings) -> numpy type characters
_SCALARS = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_ENDIAN = {"binary_little_endian": "<", "binary_big_endian": ">"}


def ply_instances(path: Path, data: bytes, warnings: list[str]) -> list[Instance]:
    """The PLY's mesh, named after the file."""
    arrays = read_binary_triangles(data)
    if arrays is not None:
        vertices, faces = arrays
        return [Instance(path.stem, np.eye(4), vertices, faces, DEFAULT_MATERIAL)]
    from .sandbox import mesh_nodes, trimesh_scene

    tscene = trimesh_scene(path, data, {})
    try:
        return [
            Instance(path.stem, transform, geom.vertices, geom.faces, DEFAULT_MATERIAL)
            for frame, transform, geom_name, geom in mesh_nodes(tscene, warnings)
        ]
    except Exception as exc:
        raise fail(path, f"malformed PLY ({short_error(exc)})") from None


def _header(data: bytes) -> tuple[list[str], int] | None:
    """The header's lines and the offset of the body, or None when there is no end_header."""
    if not data.startswith(b"ply"):
        return None
    end = data.find(b"end_header", 0, 1 << 16)
    if end < 0:
        return None
    body = data.find(b"\n", end) + 1
    if body == 0:
        return None
    return data[:end].decode("ascii", "replace").splitlines(), body


def read_binary_triangles(data: bytes) -> tuple[np.ndarray, np.ndarray] | None:
    """(float64 (N, 3) vertices, int64 (F, 3) faces) of a binary PLY whose elements hold scalar
    properties only, but for the faces' one index list, every face a triangle; else None.

    The arrays equal what trimesh's reader gives (x, y, z widened to float64, indices to int64).
    """
    found = _header(data)
    if found is None:
        return None
    lines, offset = found
    endian, elements = None, []  # [name, count, [(property, type)] or ("list", count_t, index_t)]
    for line in lines[1:]:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) == 3:
            endian = _ENDIAN.get(words[1])
        elif words[0] == "element" and len(words) == 3 and words[2].isdigit():
            elements.append([words[1], int(words[2]), []])
        elif words[0] == "property" and elements and len(words) == 3 and words[1] in _SCALARS:
            elements[-1][2].append((words[2], _SCALARS[words[1]]))
        elif (words[0] == "property" and elements and len(words) == 5 and words[1] == "list"
              and words[2] in _SCALARS and words[3] in _SCALARS
              and words[4] in ("vertex_indices", "vertex_index")):
            elements[-1][2].append(("list", _SCALARS[words[2]], _SCALARS[words[3]]))
        else:
            return None
    if endian is None:
        return None
    vertices = faces = None
    for name, count, props in elements:
        lists = [p for p in props if p[0] == "list"]
        if lists:
            if name != "face" or len(props) != 1 or faces is not None:
                return None
            _, count_t, index_t = lists[0]
            if index_t[0] == "f":
                return None
            row = np.dtype([("n", endian + count_t), ("i", endian + index_t, (3,))])
        else:
            row = np.dtype([(p, endian + t) for p, t in props])
        size = row.itemsize * count
        if offset + size > len(data):
            return None
        block = np.frombuffer(data, dtype=row, count=count, offset=offset)
        offset += size
        if name == "vertex":
            if vertices is not None or not all(k in row.names for k in "xyz"):
                return None
            vertices = np.empty((count, 3), dtype=np.float64)  # one array, no per-axis temporaries
            for axis, k in enumerate("xyz"):
                vertices[:, axis] = block[k]
        elif name == "face":
            if not lists or np.any(block["n"] != 3):  # polygons: trimesh triangulates them
                return None
            faces = block["i"].astype(np.int64)
    if vertices is None or faces is None or len(faces) == 0:
        return None
    return vertices, faces
