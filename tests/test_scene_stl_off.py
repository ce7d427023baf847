"""STL (binary, ASCII) and OFF scenes: triangles as written by hand and as trimesh reads them,
one-line errors for malformed files, header counts refused before anything is allocated."""
from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from slicemap_cli.errors import SceneError
from slicemap_cli.scene import load_scene

TRIANGLES = [[(0, 0, 0), (1, 0, 0), (0, 1, 0)], [(0, 0, 0), (0, 1, 0), (0, 0, 2.5)]]


def binary_stl(triangles: list, header: bytes = b"binary", count: int | None = None) -> bytes:
    body = b"".join(struct.pack("<3f", 0, 0, 0) + b"".join(struct.pack("<3f", *c) for c in t) + b"\0\0"
                    for t in triangles)
    return header.ljust(80, b" ") + struct.pack("<I", len(triangles) if count is None else count) + body


def ascii_stl(solids: dict[str, list]) -> bytes:
    out = []
    for name, triangles in solids.items():
        out.append(f"solid {name}")
        for t in triangles:
            out += ["  facet normal 0 0 0", "    outer loop"] + [f"      vertex {x} {y} {z}" for x, y, z in t]
            out += ["    endloop", "  endfacet"]
        out.append(f"endsolid {name}")
    return ("\n".join(out) + "\n").encode()


def triangles_of(scene) -> list:
    return scene.vertices[scene.faces].tolist()


def test_binary_stl_even_with_a_solid_header(tmp_path: Path) -> None:
    for header in (b"binary", b"solid but binary"):
        path = tmp_path / "m.stl"
        path.write_bytes(binary_stl(TRIANGLES, header))
        scene = load_scene(path)
        assert triangles_of(scene) == [[list(map(float, c)) for c in t] for t in TRIANGLES]
        assert [o.name for o in scene.objects] == ["m"]


def test_ascii_stl_one_object_per_solid(tmp_path: Path) -> None:
    path = tmp_path / "parts.stl"
    path.write_bytes(ascii_stl({"wing": TRIANGLES[:1], "tail": TRIANGLES[1:]}))
    scene = load_scene(path)
    assert [o.name for o in scene.objects] == ["wing", "tail"]
    assert triangles_of(scene) == [[list(map(float, c)) for c in t] for t in TRIANGLES]


def test_off_polygons_become_fans_and_colours_are_ignored(tmp_path: Path) -> None:
    path = tmp_path / "quad.off"
    path.write_text("OFF # a comment\n5 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n0 0 1\n"
                    "4 0 1 2 3 255 0 0\n3 0 1 4\n")
    scene = load_scene(path)
    assert scene.faces.tolist() == [[0, 1, 2], [0, 2, 3], [0, 1, 4]]
    path.write_text("COFF\n3 1 0\n0 0 0 1 1 1 1\n1 0 0 1 1 1 1\n0 1 0 1 1 1 1\n3 0 1 2\n")
    assert triangles_of(load_scene(path)) == [[[0, 0, 0], [1, 0, 0], [0, 1, 0]]]


def test_same_triangles_and_watertightness_as_trimesh(tmp_path: Path) -> None:
    trimesh = pytest.importorskip("trimesh")
    mesh = trimesh.creation.icosphere(subdivisions=2)
    mesh.export(tmp_path / "b.stl")
    (tmp_path / "a.stl").write_text(trimesh.exchange.stl.export_stl_ascii(mesh))
    mesh.export(tmp_path / "o.off")
    for name in ("b.stl", "a.stl", "o.off"):
        ours = load_scene(tmp_path / name)
        theirs = trimesh.load(tmp_path / name, process=False)
        np.testing.assert_allclose(ours.vertices[ours.faces], np.asarray(theirs.vertices)[theirs.faces], atol=1e-9)
        assert ours.objects[0].watertight


@pytest.mark.parametrize("name, data, phrase", [
    ("short.stl", b"abc", "shorter than a binary STL header"),
    ("claims.stl", binary_stl(TRIANGLES, count=10**9), "claims 1000000000 triangles"),
    ("loop.stl", b"solid a\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nendloop\nendfacet\n",
     "1 facet loops but 2 vertices"),
    ("nan.stl", ascii_stl({"a": [[(0, 0, 0), (1, 0, 0), ("x", 1, 0)]]}), "is not three numbers"),
    ("empty.stl", b"solid empty\nendsolid empty\n", "no triangles"),
    ("huge.off", b"OFF\n999999999 1 0\n", "claims 999999999 vertices"),
    ("short.off", b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1\n3 0 1 2\n", "vertex 2 is not three numbers"),
    ("index.off", b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n", "out of range"),
    ("face.off", b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1\n", "face 0 is not"),
    ("binary.off", b"OFF BINARY\n", "binary OFF is not supported"),
    ("ply.off", b"ply\nformat ascii 1.0\n", "not OFF"),
])
def test_malformed_files_fail_with_one_line(tmp_path: Path, name: str, data: bytes, phrase: str) -> None:
    path = tmp_path / name
    path.write_bytes(data)
    with pytest.raises(SceneError) as err:
        load_scene(path)
    assert phrase in str(err.value) and str(path) in str(err.value) and "\n" not in str(err.value)


STL_SEED = binary_stl(TRIANGLES)
OFF_SEED = b"OFF\n4 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n3 0 1 2\n3 0 2 3\n"


@settings(max_examples=60, deadline=None)
@given(st.sampled_from([("f.stl", STL_SEED), ("f.stl", ascii_stl({"a": TRIANGLES})), ("f.off", OFF_SEED)]),
       st.integers(0, 400), st.binary(min_size=0, max_size=8), st.booleans())
def test_mangled_files_only_raise_scene_error(tmp_path_factory, seed, at, junk, cut) -> None:
    name, data = seed
    at = at % (len(data) + 1)
    mangled = data[:at] if cut else data[:at] + junk + data[at + len(junk):]
    path = tmp_path_factory.mktemp("fuzz") / name
    path.write_bytes(mangled)
    try:
        load_scene(path)
    except SceneError as exc:
        assert "\n" not in str(exc)


def test_voxelize_reads_stl_and_off(tmp_path: Path, invoke) -> None:
    (tmp_path / "m.stl").write_bytes(binary_stl(TRIANGLES))
    (tmp_path / "m.off").write_text("OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n0 0 2.5\n3 0 1 2\n3 0 2 3\n")
    a = invoke("voxelize", tmp_path / "m.stl", "-r", "16", "--backend", "cpu", "-o", tmp_path / "a.npy")
    b = invoke("voxelize", tmp_path / "m.off", "-r", "16", "--backend", "cpu", "-o", tmp_path / "b.npy")
    assert a.exit_code == 0 and b.exit_code == 0
    assert (tmp_path / "a.npy").read_bytes() == (tmp_path / "b.npy").read_bytes()
