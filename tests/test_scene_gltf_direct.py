"""The direct glTF reader (scene.gltf_direct) gives bitwise what the trimesh path gives.

The oracle is the trimesh path itself, forced by making the direct reader decline: every file is
loaded both ways and the Scenes (arrays and their dtypes, objects, warnings, or the error) and
the instances (names, world matrices byte for byte, materials) must be equal. The files are the
real ones in ../shared/scenes, the sample scenes, the committed bad files, and glTFs written
here to reach each case: TRS and matrix nodes, deep hierarchies, strided and interleaved
accessors, every index type, quantized positions, mirrors, several primitives, several scenes,
cameras, instancing; and the cases the reader must leave to trimesh.
"""
from __future__ import annotations

import base64
import json
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from slicemap_cli.errors import SceneError
from slicemap_cli.scene import gltf, gltf_direct, load_scene

REPO = Path(__file__).resolve().parents[1]
BAD = REPO / "tests" / "data" / "bad"
SHARED_FILES = [
    "gltf/2CylinderEngine.glb", "gltf/BoxInterleaved.glb", "gltf/BoxTextured/BoxTextured.gltf",
    "gltf/BoxTextured-Embedded/BoxTextured.gltf", "gltf/CesiumMilkTruck.glb", "gltf/DragonAttenuation.glb",
    "gltf/Duck.glb",
    "animated/assimp/AnimatedMorphCube/glTF/AnimatedMorphCube.gltf", "animated/assimp/SimpleMorph/glTF/SimpleMorph.gltf",
    "animated/assimp/simple_skin/quad_skin.glb", "animated/assimp/simple_skin/simple_skin.gltf",
    "animated/khronos/AnimatedTriangle.gltf", "animated/khronos/BoxAnimated.gltf", "animated/khronos/CesiumMan.glb",
    "animated/khronos/RiggedFigure.gltf", "animated/khronos/RiggedSimple.gltf", "animated/khronos/SimpleMorph.gltf",
    "animated/khronos/SimpleSkin.gltf",
]
#: quad_skin.glb has vertex colours (COLOR_0), which the direct reader leaves to trimesh.
SHARED_FALLBACK = {"animated/assimp/simple_skin/quad_skin.glb"}


# -- loading both ways -----------------------------------------------------------------------


def _both_ways(monkeypatch, path: Path) -> tuple[tuple, tuple, bool]:
    """(direct result, trimesh result, whether the direct reader answered); a result is
    (Scene or error text, instances or error text)."""
    answered = []
    direct = gltf_direct.direct_placements

    def spy(*args):
        placements = direct(*args)
        answered.append(placements is not None)
        return placements

    def load(reader):
        monkeypatch.setattr(gltf, "direct_placements", reader)
        out = []
        for call in (lambda: load_scene(path), lambda: _instances(path)):
            try:
                out.append(call())
            except SceneError as exc:
                out.append(str(exc))
        return tuple(out)

    got = load(spy)
    want = load(lambda *args: None)
    monkeypatch.setattr(gltf, "direct_placements", direct)
    return got, want, any(answered)


def _instances(path: Path) -> list:
    data, ext = path.read_bytes(), path.suffix.lower()
    return gltf.gltf_instances(path, data, ext, False, [])


def _assert_array_same(a: np.ndarray, b: np.ndarray) -> None:
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape
    assert a.tobytes() == b.tobytes()


def _assert_same(got: tuple, want: tuple) -> None:
    (scene, instances), (scene_t, instances_t) = got, want
    if isinstance(scene_t, str) or isinstance(scene, str):
        assert scene == scene_t
    else:
        for key in ("vertices", "faces", "face_object"):
            _assert_array_same(getattr(scene, key), getattr(scene_t, key))
        assert repr(scene.objects) == repr(scene_t.objects)
        assert scene.warnings == scene_t.warnings
        assert (scene.source, scene.sha256) == (scene_t.source, scene_t.sha256)
    if isinstance(instances_t, str) or isinstance(instances, str):
        assert instances == instances_t
        return
    assert len(instances) == len(instances_t)
    for a, b in zip(instances, instances_t):
        assert (a.name, repr(a.material)) == (b.name, repr(b.material))
        _assert_array_same(np.asarray(a.transform, dtype=np.float64), np.asarray(b.transform, dtype=np.float64))
        _assert_array_same(np.asarray(a.vertices), np.asarray(b.vertices))
        _assert_array_same(np.asarray(a.faces, dtype=np.int64), np.asarray(b.faces, dtype=np.int64))


def _check(monkeypatch, path: Path, direct: bool = True) -> tuple:
    got, want, answered = _both_ways(monkeypatch, path)
    _assert_same(got, want)
    assert answered == direct, "the direct reader answered" if answered else "the direct reader declined"
    return got


# -- the real files --------------------------------------------------------------------------


@pytest.mark.parametrize("rel", SHARED_FILES)
def test_shared_scenes_equal_the_trimesh_path(monkeypatch, shared_scenes, rel):
    _check(monkeypatch, shared_scenes / rel, direct=rel not in SHARED_FALLBACK)


@pytest.mark.parametrize("name", ["room.gltf", "tree.glb"])
def test_sample_scenes_equal_the_trimesh_path(monkeypatch, sample_scenes, name):
    _check(monkeypatch, sample_scenes / name)


@pytest.mark.parametrize("name", sorted(p.name for p in BAD.glob("*.gl*")))
def test_bad_files_fail_the_same_way(monkeypatch, name):
    # the checks refuse most of them before either reader runs; the rest fail in load.py
    scene, _ = _check(monkeypatch, BAD / name, direct=name in ("huge_index.gltf", "inf_vertex.gltf"))
    assert isinstance(scene, str)


def test_loading_duck_does_not_import_trimesh(shared_scenes, tmp_path):
    code = (
        "import sys; from slicemap_cli.scene import load_scene; s = load_scene(sys.argv[1]); "
        "assert s.triangle_count == 4212, s.triangle_count; "
        "print(sorted(m for m in ('trimesh', 'scipy', 'networkx') if m in sys.modules))"
    )
    path = shared_scenes / "gltf" / "Duck.glb"
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_loading_a_generated_gltf_does_not_import_trimesh(tmp_path):
    path = _write(tmp_path / "h.gltf", *_hierarchy())
    code = (
        "import sys; from slicemap_cli.scene import load_scene; s = load_scene(sys.argv[1]); "
        "assert s.triangle_count > 0; print('trimesh' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# -- generated files -------------------------------------------------------------------------


class Gltf:
    """A glTF under construction: one binary blob, accessors written as the test asks."""

    def __init__(self):
        self.blob = bytearray()
        self.views, self.accessors, self.meshes, self.nodes = [], [], [], []
        self.extra: dict = {}

    def _align(self):
        while len(self.blob) % 4:
            self.blob.append(0)

    def accessor(self, values, dtype, kind, *, stride=None, lead=0, normalized=False, component=None) -> int:
        """Write ``values`` as ``dtype``; ``stride`` pads each row to that many bytes, ``lead``
        puts that many junk bytes before the data (the accessor's byteOffset)."""
        array = np.ascontiguousarray(np.asarray(values).astype(dtype))
        rows = array.reshape(len(array), -1)
        self._align()
        start = len(self.blob)
        self.blob.extend(b"\xab" * lead)
        row_bytes = rows.itemsize * rows.shape[1]
        for row in rows:
            self.blob.extend(row.tobytes())
            if stride:
                self.blob.extend(b"\xcd" * (stride - row_bytes))
        view = {"buffer": 0, "byteOffset": start, "byteLength": len(self.blob) - start}
        if stride:
            view["byteStride"] = stride
        self.views.append(view)
        codes = {"i1": 5120, "u1": 5121, "i2": 5122, "u2": 5123, "u4": 5125, "f4": 5126}
        acc = {"bufferView": len(self.views) - 1, "count": len(array), "type": kind,
               "componentType": component or codes[np.dtype(dtype).str[1:]]}
        if lead:
            acc["byteOffset"] = lead
        if normalized:
            acc["normalized"] = True
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def interleaved(self, positions, normals) -> tuple[int, int]:
        """POSITION and NORMAL sharing one bufferView, stride 24."""
        p, n = np.asarray(positions, "<f4"), np.asarray(normals, "<f4")
        self._align()
        start = len(self.blob)
        for a, b in zip(p, n):
            self.blob.extend(a.tobytes() + b.tobytes())
        self.views.append({"buffer": 0, "byteOffset": start, "byteLength": len(self.blob) - start, "byteStride": 24})
        j = len(self.views) - 1
        self.accessors.append({"bufferView": j, "count": len(p), "type": "VEC3", "componentType": 5126})
        self.accessors.append({"bufferView": j, "byteOffset": 12, "count": len(n), "type": "VEC3", "componentType": 5126})
        return len(self.accessors) - 2, len(self.accessors) - 1

    def mesh(self, *prims, name=None) -> int:
        self.meshes.append({"primitives": list(prims), **({"name": name} if name is not None else {})})
        return len(self.meshes) - 1

    def node(self, **fields) -> int:
        self.nodes.append(fields)
        return len(self.nodes) - 1

    def header(self, roots=None, **top) -> tuple[dict, bytes]:
        children = {c for n in self.nodes for c in n.get("children", [])}
        if roots is None:
            roots = [i for i in range(len(self.nodes)) if i not in children]
        self._align()
        header = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": roots}],
                  "nodes": self.nodes, "meshes": self.meshes, "accessors": self.accessors,
                  "bufferViews": self.views, "buffers": [{"byteLength": len(self.blob)}]}
        header.update(self.extra)
        header.update(top)
        return header, bytes(self.blob)


TETRA_V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64) + [0.25, -0.5, 0.125]
TETRA_F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def _tetra(g: Gltf, index_type="<u2", **kw) -> dict:
    return {"attributes": {"POSITION": g.accessor(TETRA_V, "<f4", "VEC3", **kw)},
            "indices": g.accessor(TETRA_F.reshape(-1), index_type, "SCALAR")}


def _quat(x, y, z, w) -> list[float]:
    """A float32-rounded unit quaternion: not quite unit in float64, so fix_rigid has work."""
    q = np.array([x, y, z, w], dtype=np.float64)
    return [float(v) for v in (q / np.linalg.norm(q)).astype(np.float32)]


def _write(path: Path, header: dict, blob: bytes, form: str | None = None) -> Path:
    """As .glb (BIN chunk), .gltf with a data: URI, or .gltf + .bin (form 'bin')."""
    header = json.loads(json.dumps(header))
    if path.suffix == ".glb":
        raw = json.dumps(header).encode()
        raw += b" " * (-len(raw) % 4)
        blob = blob + b"\0" * (-len(blob) % 4)
        body = struct.pack("<II", len(raw), 0x4E4F534A) + raw + struct.pack("<II", len(blob), 0x004E4942) + blob
        path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body)
        return path
    if form == "bin":
        header["buffers"][0]["uri"] = path.stem + ".bin"
        path.with_suffix(".bin").write_bytes(blob)
    else:
        header["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(blob).decode()
    path.write_text(json.dumps(header))
    return path


def _hierarchy() -> tuple[dict, bytes]:
    """TRS and matrix nodes four deep, mirrored and nested, one mesh instanced three times."""
    g = Gltf()
    m = g.mesh(_tetra(g), name="tetra")
    leaf = g.node(name="leaf", mesh=m, translation=[0.1, 0.2, -0.3], rotation=_quat(0.3, -0.2, 0.1, 0.9),
                  scale=[1.5, 0.5, 2.0])
    mid = g.node(children=[leaf], rotation=_quat(0.0, 0.7, 0.0, 0.7), translation=[3, 0, 1])
    mirrored = g.node(mesh=m, scale=[-1, 1, 1], translation=[0, 2, 0])
    matrix = np.eye(4)
    matrix[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    matrix[:3, 3] = [5, 6, 7]
    top = g.node(name="top", children=[mid, mirrored], matrix=matrix.T.reshape(-1).tolist())
    g.node(name="root", children=[top], rotation=_quat(0.1, 0.2, 0.3, 0.9), scale=[2, 2, 2])
    g.node(mesh=m, matrix=[1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 1, 2, 3, 1])  # a root, matrix only
    g.node(name="world", mesh=m, rotation=_quat(0.5, 0.5, 0.5, 0.5))  # trimesh renames its frame
    return g.header()


def _formats() -> tuple[dict, bytes]:
    """Every index type, strides, byteOffsets, interleaving, non-indexed triangles."""
    g = Gltf()
    prims = [_tetra(g, "<u1"), _tetra(g, "<u2", stride=16), _tetra(g, "<u4", stride=20, lead=8)]
    normals = np.tile([[0.0, 0.0, 1.0]], (4, 1))
    pos, nor = g.interleaved(TETRA_V, normals)
    prims.append({"attributes": {"POSITION": pos, "NORMAL": nor},
                  "indices": g.accessor(TETRA_F.reshape(-1), "<u2", "SCALAR", lead=4)})
    soup = TETRA_V[TETRA_F.reshape(-1)]
    prims.append({"attributes": {"POSITION": g.accessor(soup, "<f4", "VEC3")}})  # drawArrays
    prims.append({"attributes": {"POSITION": g.accessor(soup, "<f4", "VEC3", stride=12)}, "mode": 4})
    for k, prim in enumerate(prims):
        g.node(name=f"n{k}", mesh=g.mesh(prim, name=f"m{k}"), translation=[k, 0, 0])
    return g.header()


def _quantized() -> tuple[dict, bytes]:
    """KHR_mesh_quantization: normalized int8/uint8/int16/uint16 positions, and plain integers."""
    g = Gltf()
    grid = np.array([[0, 0, 0], [100, 0, 0], [0, 100, 0], [0, 0, 100]])
    cases = [("<i1", True, grid), ("<u1", True, grid + 20), ("<i2", True, grid * 300 - 5000),
             ("<u2", True, grid * 600), ("<i2", False, grid - 50), ("<u2", False, grid), ("<f4", True, grid / 7)]
    for k, (dtype, normalized, values) in enumerate(cases):
        prim = {"attributes": {"POSITION": g.accessor(values, dtype, "VEC3", normalized=normalized, stride=8 if k % 2 else None)},
                "indices": g.accessor(TETRA_F.reshape(-1), "<u1", "SCALAR")}
        g.node(mesh=g.mesh(prim), scale=[3, 3, 3], translation=[0, k, 0])
    return g.header(extensionsUsed=["KHR_mesh_quantization"], extensionsRequired=["KHR_mesh_quantization"])


def _primitives() -> tuple[dict, bytes]:
    """Several primitives per mesh (a fan among them, which trimesh skips and both readers fan), materials, a root
    multi-primitive node whose matrix is within 1e-8 of the identity, a node without mesh."""
    g = Gltf()
    materials = [{"pbrMetallicRoughness": {"baseColorFactor": [1, 0, 0, 0.3]}, "alphaMode": "BLEND"},
                 {"alphaMode": "MASK", "alphaCutoff": 0.2}]
    a, b = dict(_tetra(g), material=0), dict(_tetra(g, "<u4"), material=1)
    fan = dict(_tetra(g), mode=6)
    m = g.mesh(a, fan, b, _tetra(g, "<u1"), name="parts")
    g.node(name="near", mesh=m, translation=[1e-9, 0, 0])
    g.node(mesh=m, translation=[0, 0, 4])
    g.node(name="empty", translation=[9, 9, 9])
    g.node(name="single", mesh=g.mesh(b, fan), rotation=_quat(0.2, 0.1, 0.0, 0.95))
    return g.header(materials=materials)


def _scenes() -> tuple[dict, bytes]:
    """Two scenes, the second one the default; the first one's nodes are not placed."""
    g = Gltf()
    m = g.mesh(_tetra(g))
    g.node(name="in first", mesh=m)
    g.node(name="in second", mesh=m, translation=[1, 1, 1])
    g.node(name="child", mesh=m, translation=[0, 0, 1], scale=[1, 1, -1])
    g.nodes[1]["children"] = [2]
    header, blob = g.header(roots=[0])
    header["scenes"].append({"nodes": [1]})
    header["scene"] = 1
    return header, blob


def _float32_rotation(k: int) -> list[float]:
    """A column-major rotation matrix rounded to float32, as exporters write them: off rigid
    by ~1e-7, which trimesh's fix_rigid squares up."""
    c, s = np.cos(0.3 + k), np.sin(0.3 + k)
    m = np.array([[c, -s, 0, 1.5], [s, c, 0, -2], [0, 0, 1, k], [0, 0, 0, 1]])
    return [float(v) for v in m.T.reshape(-1).astype(np.float32)]


def _chain() -> tuple[dict, bytes]:
    """A deep chain whose links are near the identity (dropped) or nearly rigid (repaired)."""
    g = Gltf()
    m = g.mesh(_tetra(g), _tetra(g))
    parent = None
    for k in range(8):
        fields = [{"translation": [5e-9, 0, 0]}, {"rotation": _quat(0.01 * k, 0.3, 0.1, 0.9)},
                  {"matrix": _float32_rotation(k)}, {"scale": [1, 1, 1.0000000001]}][k % 4]
        node = g.node(mesh=m if k % 3 == 2 else g.mesh(_tetra(g)), **fields)
        if parent is not None:
            g.nodes[parent]["children"] = [node]
        parent = node
    return g.header()


def _cameras() -> tuple[dict, bytes]:
    """Camera nodes leave the scene, mesh and all, in the order trimesh visits them (a stack),
    until one has a complete perspective camera; camera nodes visited after it stay."""
    g = Gltf()
    m = g.mesh(_tetra(g))
    perspective = {"aspectRatio": 1.5, "yfov": 0.66, "znear": 0.1, "zfar": 100}
    g.extra["cameras"] = [{"type": "perspective", "perspective": perspective},
                          {"type": "perspective", "perspective": {"yfov": 0.5, "znear": 0.1}},
                          {"type": "orthographic", "orthographic": {"xmag": 1, "ymag": 1, "znear": 0, "zfar": 1}},
                          {"type": "perspective", "perspective": perspective, "name": "Lens"}]
    g.node(name="kept 1", mesh=m, camera=1, translation=[1, 0, 0])
    g.node(name="kept 2", mesh=m, camera=2, translation=[2, 0, 0])
    g.node(name="kept 3", mesh=m, camera=0, translation=[3, 0, 0])  # visited after the taken one
    g.node(name="taken", mesh=m, camera=3, translation=[4, 0, 0])
    g.node(name="gone 1", mesh=m, camera=2, translation=[5, 0, 0])  # orthographic: skipped too
    g.node(name="gone 2", mesh=m, camera=1, translation=[6, 0, 0])  # incomplete: skipped too
    g.node(name="plain", mesh=m, translation=[7, 0, 0])
    return g.header(roots=[0, 1, 2, 3, 4, 5, 6])  # the stack visits 6, 5, 4, 3, then 2, 1, 0


def _unnamed_camera() -> tuple[dict, bytes]:
    g = Gltf()
    g.extra["cameras"] = [{"type": "perspective", "perspective": {"aspectRatio": 1, "yfov": 1, "znear": 1}}]
    g.node(mesh=g.mesh(_tetra(g)), rotation=_quat(0.1, 0.1, 0.1, 0.9))
    g.node(camera=0, matrix=[1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 4, 5, 6, 1])
    return g.header()


GENERATED = {
    "hierarchy": _hierarchy, "formats": _formats, "quantized": _quantized, "primitives": _primitives,
    "scenes": _scenes, "chain": _chain, "cameras": _cameras, "unnamed_camera": _unnamed_camera,
}


@pytest.mark.parametrize("form", ["glb", "gltf", "bin"])
@pytest.mark.parametrize("case", sorted(GENERATED))
def test_generated_gltf_equals_the_trimesh_path(monkeypatch, tmp_path, case, form):
    header, blob = GENERATED[case]()
    path = _write(tmp_path / f"{case}.{'glb' if form == 'glb' else 'gltf'}", header, blob, form)
    scene, _ = _check(monkeypatch, path)
    assert not isinstance(scene, str), scene


def test_generated_cases_reach_what_they_are_for(monkeypatch, tmp_path):
    """The generated files really hold mirrors, repaired rotations, dropped links, cameras."""
    repaired, dropped = [], []
    fix_rigid, multiply = gltf_direct._fix_rigid, gltf_direct._multiply
    monkeypatch.setattr(gltf_direct, "_fix_rigid", lambda m: repaired.append(fix_rigid(m) is not m) or fix_rigid(m))

    def spy(matrices):
        out = multiply(matrices)
        dropped.append(len([m for m in matrices if np.abs(m - np.eye(4)).max() <= 1e-8]))
        return out

    monkeypatch.setattr(gltf_direct, "_multiply", spy)
    scene = load_scene(_write(tmp_path / "c.glb", *_chain()))
    assert any(repaired) and any(dropped) and scene.objects
    names = [o.name for o in load_scene(_write(tmp_path / "cam.glb", *_cameras())).objects]
    assert names == ["kept 1", "kept 2", "kept 3", "plain"]
    names = [o.name for o in load_scene(_write(tmp_path / "s.glb", *_scenes())).objects]
    assert names == ["in second", "child"]
    parts = load_scene(_write(tmp_path / "p.glb", *_primitives()))
    assert [o.name for o in parts.objects][:5] == ["near", "near#2", "near#3", "near#4", "parts"]  # fans read
    assert parts.objects[0].alpha_mode == "BLEND" and not any("TRIANGLE_FAN" in w for w in parts.warnings)


def test_no_scenes_places_nothing_either_way(monkeypatch, tmp_path):
    header, blob = _hierarchy()
    del header["scenes"], header["scene"]
    scene, _ = _check(monkeypatch, _write(tmp_path / "none.glb", header, blob))
    assert "no triangles" in scene


# -- what the direct reader leaves to trimesh ------------------------------------------------


def _strip() -> tuple[dict, bytes]:
    g = Gltf()
    g.node(mesh=g.mesh(dict(_tetra(g), mode=5)))
    return g.header()


def _points() -> tuple[dict, bytes]:
    g = Gltf()
    g.node(mesh=g.mesh(_tetra(g), dict(_tetra(g), mode=0)))
    return g.header()


def _colors() -> tuple[dict, bytes]:
    g = Gltf()
    prim = _tetra(g)
    prim["attributes"]["COLOR_0"] = g.accessor(np.ones((4, 4)), "<f4", "VEC4")
    g.node(mesh=g.mesh(prim))
    return g.header()


def _two_parents() -> tuple[dict, bytes]:
    g = Gltf()
    leaf = g.node(mesh=g.mesh(_tetra(g)))
    g.node(children=[leaf], translation=[1, 0, 0])
    g.node(children=[leaf], translation=[0, 1, 0])
    return g.header(roots=[1, 2])


def _camera_with_child() -> tuple[dict, bytes]:
    g = Gltf()
    g.extra["cameras"] = [{"type": "perspective", "perspective": {"aspectRatio": 1, "yfov": 1, "znear": 1}}]
    leaf = g.node(mesh=g.mesh(_tetra(g)))
    g.node(camera=0, children=[leaf])
    g.node(mesh=0, name="other")
    return g.header()


def _colliding_camera() -> tuple[dict, bytes]:
    g = Gltf()
    g.extra["cameras"] = [{"name": "Cube", "perspective": {"aspectRatio": 1, "yfov": 1, "znear": 1}}]
    g.node(name="Cube", mesh=g.mesh(_tetra(g)), translation=[1, 2, 3])
    g.node(name="Camera", camera=0, translation=[0, 0, 9])
    return g.header()


def _odd_index_count() -> tuple[dict, bytes]:
    g = Gltf()
    prim = {"attributes": {"POSITION": g.accessor(TETRA_V, "<f4", "VEC3")},
            "indices": g.accessor([0, 1, 2, 3], "<u2", "SCALAR")}
    g.node(mesh=g.mesh(prim))
    return g.header()


def _bad_rotation() -> tuple[dict, bytes]:
    g = Gltf()
    g.node(mesh=g.mesh(_tetra(g)), rotation=[0, 0, 1])
    return g.header()


def _int_name() -> tuple[dict, bytes]:
    g = Gltf()
    g.node(mesh=g.mesh(_tetra(g)), name=7)
    return g.header()


FALLBACK = {
    "strip": _strip, "points": _points, "colors": _colors, "two_parents": _two_parents,
    "camera_with_child": _camera_with_child, "colliding_camera": _colliding_camera,
    "odd_index_count": _odd_index_count, "bad_rotation": _bad_rotation, "int_name": _int_name,
}


@pytest.mark.parametrize("case", sorted(FALLBACK))
def test_cases_left_to_trimesh_are_unchanged(monkeypatch, tmp_path, case):
    header, blob = FALLBACK[case]()
    _check(monkeypatch, _write(tmp_path / f"{case}.glb", header, blob), direct=False)


def test_bom_and_extensions_are_left_to_trimesh(monkeypatch, tmp_path):
    header, blob = _hierarchy()
    path = _write(tmp_path / "bom.gltf", header, blob)
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
    _check(monkeypatch, path, direct=False)
    for extension in ("EXT_mesh_gpu_instancing", "KHR_draco_mesh_compression"):
        header, blob = _hierarchy()
        header["extensionsUsed"] = [extension]
        _check(monkeypatch, _write(tmp_path / "ext.glb", header, blob), direct=False)


def test_a_buffer_file_name_with_base64_is_left_to_trimesh(monkeypatch, tmp_path):
    header, blob = _hierarchy()
    path = _write(tmp_path / "b.gltf", header, blob, "bin")
    (tmp_path / "x-base64,b.bin").write_bytes(blob)
    doc = json.loads(path.read_text())
    doc["buffers"][0]["uri"] = "x-base64,b.bin"
    path.write_text(json.dumps(doc))
    _check(monkeypatch, path, direct=False)


# -- the pieces against trimesh's own functions ----------------------------------------------


def test_matrix_pieces_equal_trimesh_functions():
    trimesh = pytest.importorskip("trimesh")
    from trimesh.scene.transforms import SceneGraph

    rng = np.random.default_rng(7)
    for _ in range(200):
        q = rng.normal(size=4).astype(np.float32).astype(np.float64)
        _assert_array_same(gltf_direct._quaternion_matrix(q), trimesh.transformations.quaternion_matrix(q))
    _assert_array_same(gltf_direct._quaternion_matrix([0, 0, 0, 0]), trimesh.transformations.quaternion_matrix([0, 0, 0, 0]))
    repaired = 0
    for k in range(100):
        chain = []
        for j in range(1 + k % 5):
            m = trimesh.transformations.quaternion_matrix(rng.normal(size=4))
            m[:3, 3] = rng.normal(size=3)
            m = m.astype(np.float32).astype(np.float64)  # off rigid by ~1e-7: repaired
            if j % 3 == 1:
                m = np.eye(4) + rng.normal(size=(4, 4)) * 1e-9 * np.r_[np.ones(3), 0][:, None]
            chain.append(m)
        graph = SceneGraph()
        frames = ["world"] + [f"f{j}" for j in range(len(chain))]
        for j, m in enumerate(chain):
            graph.update(frame_from=frames[j], frame_to=frames[j + 1], matrix=m)
        want, _ = graph.get(frames[-1])
        links = [np.array(m, dtype=np.float64) for m in chain]
        got = gltf_direct._multiply(links) if len(links) > 1 else links[0]
        fixed = gltf_direct._fix_rigid(got)
        repaired += fixed is not got
        _assert_array_same(fixed, want)
    assert repaired > 10


# -- TRIANGLE_FAN (mode 6): trimesh skips fans, both readers here fan them ----------------------

#: A pentagon fan around vertex 4: five vertices, listed out of order by the indices.
FAN_V = np.array([[0, 0, 0], [2, 0, 0], [3, 2, 0], [1, 3, 0], [-1, 2, 0]], dtype=np.float64)
FAN_INDICES = [4, 0, 1, 2, 3]
#: By hand, glTF 2.0 spec 3.7.2.1: triangle i is (v[i+1], v[i+2], v[0]) over the index list.
FAN_FACES = [[0, 1, 4], [1, 2, 4], [2, 3, 4]]
#: Without indices the fan runs over the vertices in order: (1, 2, 0), (2, 3, 0), (3, 4, 0).
FAN_FACES_ARRAYS = [[1, 2, 0], [2, 3, 0], [3, 4, 0]]


def _fans(colors: bool = False) -> tuple[dict, bytes]:
    g = Gltf()
    indexed = {"attributes": {"POSITION": g.accessor(FAN_V, "<f4", "VEC3")},
               "indices": g.accessor(FAN_INDICES, "<u1", "SCALAR"), "mode": 6}
    arrays = {"attributes": {"POSITION": g.accessor(FAN_V, "<f4", "VEC3")}, "mode": 6}
    if colors:  # COLOR_0 sends the file down the trimesh path
        indexed["attributes"]["COLOR_0"] = g.accessor(np.ones((5, 4)), "<f4", "VEC4")
    g.node(name="indexed", mesh=g.mesh(indexed))
    g.node(name="arrays", mesh=g.mesh(arrays), translation=[0, 0, 5])
    return g.header()


def test_fan_faces_by_hand():
    assert gltf_direct.fan_faces(np.array(FAN_INDICES)).tolist() == FAN_FACES
    assert gltf_direct.fan_faces(np.arange(5)).tolist() == FAN_FACES_ARRAYS
    assert gltf_direct.fan_faces(np.array([0, 1])).shape == (0, 3)


@pytest.mark.parametrize("form", ["glb", "gltf", "bin"])
def test_the_direct_reader_fans_triangle_fans(monkeypatch, tmp_path, form):
    path = _write(tmp_path / f"fan.{'glb' if form == 'glb' else 'gltf'}", *_fans(), form)
    scene, instances = _check(monkeypatch, path, direct=True)  # and the trimesh path agrees
    assert [i.name for i in instances] == ["indexed", "arrays"]
    assert instances[0].faces.tolist() == FAN_FACES and instances[1].faces.tolist() == FAN_FACES_ARRAYS
    assert scene.triangle_count == 6 and not scene.warnings
    # every triangle of the pentagon faces +z, as the fan's winding says
    tri = scene.vertices[scene.faces]
    assert np.all(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])[:, 2] > 0)


def test_the_trimesh_path_fans_them_too(monkeypatch, tmp_path):
    scene, instances = _check(monkeypatch, _write(tmp_path / "fan.glb", *_fans(colors=True)), direct=False)
    assert instances[0].faces.tolist() == FAN_FACES and instances[1].faces.tolist() == FAN_FACES_ARRAYS
    assert not any("TRIANGLE_FAN" in w for w in scene.warnings)
