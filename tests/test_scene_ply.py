"""The direct PLY reader gives what trimesh's reader gives (the oracle), on files the tests write
byte by byte, and leaves to trimesh every file it does not fully understand."""
from __future__ import annotations

import io
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from slicemap_cli.scene import load_scene
from slicemap_cli.scene.ply import read_binary_triangles


def _ply(vertex_props, vertices, faces, endian="<", count_t="u1", index_t="i4", extra=b"", polygons=None) -> bytes:
    fmt = {"<": "binary_little_endian", ">": "binary_big_endian"}[endian]
    names = {"f4": "float", "f8": "double", "u1": "uchar", "i4": "int", "u4": "uint", "i2": "short", "u2": "ushort"}
    head = ["ply", f"format {fmt} 1.0", "comment written by the test", f"element vertex {len(vertices)}"]
    head += [f"property {names[t]} {n}" for n, t in vertex_props]
    rows = faces if polygons is None else polygons
    head += [f"element face {len(rows)}", f"property list {names[count_t]} {names[index_t]} vertex_indices"]
    body = np.zeros(len(vertices), dtype=[(n, endian + t) for n, t in vertex_props])
    for k, name in enumerate("xyz"):
        body[name] = vertices[:, k]
    out = io.BytesIO()
    out.write(("\n".join(head) + "\nend_header\n").encode())
    out.write(body.tobytes())
    for row in rows:
        out.write(np.array([len(row)], dtype=endian + count_t).tobytes())
        out.write(np.array(row, dtype=endian + index_t).tobytes())
    return out.getvalue() + extra


def _trimesh_arrays(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    mesh = trimesh.load(io.BytesIO(data), file_type="ply", process=False)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


VERTS = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.5]], dtype=np.float64) + 0.1
TRIS = np.array([[0, 1, 2], [0, 3, 1], [1, 3, 2], [2, 3, 0]])


@pytest.mark.parametrize("endian", ["<", ">"])
@pytest.mark.parametrize("props,count_t,index_t", [
    ([("x", "f4"), ("y", "f4"), ("z", "f4")], "u1", "i4"),
    ([("x", "f8"), ("y", "f8"), ("z", "f8"), ("red", "u1"), ("nx", "f4")], "u1", "u4"),
    ([("nx", "f4"), ("z", "f4"), ("x", "f4"), ("y", "f4")], "i4", "i4"),
])
def test_direct_reader_equals_trimesh(endian, props, count_t, index_t):
    data = _ply(props, VERTS, TRIS, endian, count_t, index_t)
    arrays = read_binary_triangles(data)
    assert arrays is not None
    expected = _trimesh_arrays(data)
    for got, want in zip(arrays, expected):
        assert got.dtype == want.dtype
        np.testing.assert_array_equal(got, want)


def test_polygons_and_ascii_go_to_trimesh(tmp_path):
    props = [("x", "f4"), ("y", "f4"), ("z", "f4")]
    quads = _ply(props, VERTS, None, polygons=[[0, 1, 2, 3], [3, 2, 1, 0]])
    assert read_binary_triangles(quads) is None
    assert read_binary_triangles(b"ply\nformat ascii 1.0\nelement vertex 0\nend_header\n") is None
    assert read_binary_triangles(b"not a ply") is None
    # a body shorter than the header promises is left to trimesh's error
    assert read_binary_triangles(_ply(props, VERTS, TRIS)[:-5]) is None
    path = tmp_path / "quads.ply"
    path.write_bytes(quads)
    scene = load_scene(path)  # trimesh triangulates the quads
    assert scene.triangle_count == 4


def test_loading_a_binary_ply_does_not_import_trimesh(tmp_path):
    path = tmp_path / "tet.ply"
    path.write_bytes(_ply([("x", "f4"), ("y", "f4"), ("z", "f4")], VERTS, TRIS))
    code = ("import sys; from slicemap_cli.scene import load_scene; s = load_scene(sys.argv[1]); "
            "assert s.triangle_count == 4 and s.objects[0].watertight; print('trimesh' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
