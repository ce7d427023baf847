"""load_scene: formats, world transforms, names, materials, and every way a file can be refused.

Expected values come from hand-computed matrices, the glTF JSON parsed here independently,
trimesh's own is_watertight, or files written by the tests themselves; never from load_scene.
"""
from __future__ import annotations

import base64
import hashlib
import json
import math
import os
import struct
from pathlib import Path

import numpy as np
import pytest
import trimesh

from slicemap_cli.errors import SceneError
from slicemap_cli.scene import load_scene

BAD = Path(__file__).resolve().parent / "data" / "bad"

# -- writers for generated inputs ----------------------------------------------------------------


def gltf_parts(meshes, nodes, materials=None, roots=None):
    """A glTF header and its binary blob.

    ``meshes``: list of meshes, each a list of primitives ``dict(positions=(N, 3), indices=(M,)
    or None, material=int or None, mode=int)``. ``nodes`` are written as given; ``roots`` default
    to the nodes that are nobody's child.
    """
    blob = bytearray()
    views, accessors, out_meshes = [], [], []

    def add(array, kind):
        while len(blob) % 4:
            blob.append(0)
        array = np.ascontiguousarray(array)
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": array.nbytes})
        blob.extend(array.tobytes())
        acc = {"bufferView": len(views) - 1, "count": len(array)}
        if kind == "VEC3":
            acc.update(componentType=5126, type="VEC3", min=array.min(0).tolist(), max=array.max(0).tolist())
        else:
            acc.update(componentType=5125, type="SCALAR")
        accessors.append(acc)
        return len(accessors) - 1

    for prims in meshes:
        out = []
        for prim in prims:
            entry = {"attributes": {"POSITION": add(np.asarray(prim["positions"], "<f4"), "VEC3")}}
            if prim.get("indices") is not None:
                entry["indices"] = add(np.asarray(prim["indices"], "<u4").reshape(-1), "SCALAR")
            if prim.get("material") is not None:
                entry["material"] = prim["material"]
            if prim.get("mode") is not None:
                entry["mode"] = prim["mode"]
            out.append(entry)
        out_meshes.append({"primitives": out})
    children = {c for n in nodes for c in n.get("children", [])}
    if roots is None:
        roots = [i for i in range(len(nodes)) if i not in children]
    header = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": roots}],
        "nodes": nodes,
        "meshes": out_meshes,
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": len(blob)}],
    }
    if materials:
        header["materials"] = materials
    return header, bytes(blob)


def write_glb(path: Path, header: dict, blob: bytes) -> Path:
    raw = json.dumps(header).encode()
    raw += b" " * (-len(raw) % 4)
    blob = blob + b"\0" * (-len(blob) % 4)
    body = struct.pack("<II", len(raw), 0x4E4F534A) + raw + struct.pack("<II", len(blob), 0x004E4942) + blob
    path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body)
    return path


def write_gltf(path: Path, header: dict, blob: bytes, uri: str | None = None) -> Path:
    """``uri`` None embeds the buffer as base64; else the blob goes to that file name."""
    header = json.loads(json.dumps(header))
    if uri is None:
        encoded = base64.b64encode(blob).decode()
        header["buffers"][0]["uri"] = "data:application/octet-stream;base64," + encoded
    else:
        header["buffers"][0]["uri"] = uri
        target = path.parent / uri
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(blob)
    path.write_text(json.dumps(header))
    return path


TRI = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]


def one_triangle(**prim):
    return [[dict(positions=TRI, indices=[0, 1, 2], **prim)]]


def tetra():
    """A closed tetrahedron: 4 vertices, 4 outward triangles."""
    v = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]
    f = [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]
    return v, f


def canonical(tris: np.ndarray) -> np.ndarray:
    """Triangles as a sorted array of corner-sorted rows: equal for equal sets of triangles."""
    t = np.round(np.asarray(tris, dtype=np.float64), 6)
    t = np.array([sorted(map(tuple, tri)) for tri in t])
    order = np.lexsort(t.reshape(len(t), -1).T[::-1])
    return t[order]


def object_mesh(scene, o) -> trimesh.Trimesh:
    """The object's triangles as a trimesh (the oracle for watertightness)."""
    rows = scene.faces[o.first_face : o.first_face + o.face_count]
    return trimesh.Trimesh(scene.vertices, rows, process=False)


def raises(path, phrase, **kwargs) -> str:
    with pytest.raises(SceneError) as info:
        load_scene(path, **kwargs)
    msg = str(info.value)
    assert phrase in msg, msg
    assert "\n" not in msg
    assert Path(path).name in msg
    return msg


# -- real scenes (../shared/scenes) ---------------------------------------------------------------


def test_box_variants_give_identical_triangles(shared_scenes):
    paths = [
        shared_scenes / "gltf" / "BoxTextured" / "BoxTextured.gltf",
        shared_scenes / "gltf" / "BoxTextured-Embedded" / "BoxTextured.gltf",
        shared_scenes / "gltf" / "BoxInterleaved.glb",
    ]
    scenes = [load_scene(p) for p in paths]
    reference = canonical(scenes[0].triangles())
    assert len(reference) == 12
    for s in scenes:
        assert s.triangle_count == 12
        np.testing.assert_array_equal(canonical(s.triangles()), reference)
        np.testing.assert_allclose(s.bounds(), [[-0.5] * 3, [0.5] * 3], atol=1e-6)
        assert s.objects[0].watertight  # SOURCES.md: the boxes are closed


def _glb_json(path: Path) -> dict:
    data = path.read_bytes()
    (length,) = struct.unpack_from("<I", data, 12)
    return json.loads(data[20 : 20 + length])


def test_duck_node_matrix_is_applied(shared_scenes):
    path = shared_scenes / "gltf" / "Duck.glb"
    doc = _glb_json(path)
    # walk parent chain of the mesh node by hand: world = M_root @ ... @ M_node (column-major JSON)
    parent = {c: i for i, n in enumerate(doc["nodes"]) for c in n.get("children", [])}
    node = next(i for i, n in enumerate(doc["nodes"]) if "mesh" in n)
    world, i = np.eye(4), node
    while i is not None:
        m = np.array(doc["nodes"][i].get("matrix", np.eye(4).reshape(-1).tolist())).reshape(4, 4).T
        world = m @ world
        i = parent.get(i)
    assert world[0, 0] == pytest.approx(0.01)
    acc = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]
    corners = np.array(np.meshgrid(*zip(acc["min"], acc["max"]), indexing="ij")).reshape(3, -1).T
    placed = corners @ world[:3, :3].T + world[:3, 3]
    expected = np.stack([placed.min(0), placed.max(0)])

    scene = load_scene(path)
    np.testing.assert_allclose(scene.bounds(), expected, rtol=1e-6, atol=1e-7)
    assert scene.triangle_count == 4212
    assert scene.object_names() == ["LOD3spShape"]  # the node has no name: its mesh's
    assert scene.objects[0].watertight
    assert scene.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert scene.source == str(path)


def test_engine_names_unique_and_one_object_per_placed_primitive(shared_scenes):
    path = shared_scenes / "gltf" / "2CylinderEngine.glb"
    doc = _glb_json(path)
    # count (node, triangle primitive) pairs reachable from the scene, from the JSON alone
    expected, stack = 0, list(doc["scenes"][doc.get("scene", 0)]["nodes"])
    while stack:
        n = doc["nodes"][stack.pop()]
        stack.extend(n.get("children", []))
        if "mesh" in n:
            expected += sum(p.get("mode", 4) == 4 for p in doc["meshes"][n["mesh"]]["primitives"])
    scene = load_scene(path)
    names = scene.object_names()
    assert len(scene.objects) == expected
    assert len(set(names)) == len(names)
    assert "Piston_123-844_0_Parts_1#2" in names
    assert scene.triangle_count == 121496  # SOURCES.md
    assert [o.id for o in scene.objects] == list(range(len(names)))
    # stable across runs
    assert load_scene(path, compute_watertight=False).object_names() == names


def test_watertight_agrees_with_trimesh(shared_scenes):
    for rel in ["gltf/2CylinderEngine.glb", "gltf/CesiumMilkTruck.glb", "gltf/Duck.glb"]:
        scene = load_scene(shared_scenes / rel)
        for o in scene.objects:
            mesh = object_mesh(scene, o)
            mesh.merge_vertices()
            assert o.watertight == mesh.is_watertight, (rel, o.name)


def test_classic_meshes(shared_scenes):
    bunny = load_scene(shared_scenes / "classic" / "stanford-bunny.obj")
    assert bunny.object_names() == ["stanford-bunny"]
    assert bunny.triangle_count == 69451 and not bunny.objects[0].watertight
    igea = load_scene(shared_scenes / "classic" / "igea_tris.ply")
    assert igea.object_names() == ["igea_tris"]
    assert igea.triangle_count == 268686 and igea.objects[0].watertight
    # trimesh cannot read triangle strips from PLY: it sees a point cloud
    raises(shared_scenes / "classic" / "igea_tristrip.ply", "no triangles")


# -- generated glTF -------------------------------------------------------------------------------


def test_hierarchy_places_vertex_by_hand_computed_matrix(tmp_path):
    s45 = math.sqrt(0.5)
    nodes = [
        {"name": "parent", "translation": [1, 2, 3], "children": [1]},
        # 90 degrees about z, then scale 2: (x, y, z) -> (-2y, 2x, 2z)
        {"name": "child", "rotation": [0, 0, s45, s45], "scale": [2, 2, 2], "mesh": 0},
    ]
    header, blob = gltf_parts([[dict(positions=[[1, 0, 0], [0, 1, 0], [0, 0, 1]], indices=[0, 1, 2])]], nodes)
    t = np.eye(4)
    t[:3, 3] = [1, 2, 3]
    r = np.array([[0, -1, 0, 0], [1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], float)
    s = np.diag([2.0, 2, 2, 1])
    world = t @ r @ s
    expected = (world @ np.array([[1, 0, 0, 1], [0, 1, 0, 1], [0, 0, 1, 1]], float).T).T[:, :3]
    np.testing.assert_allclose(expected[0], [1, 4, 3])  # the hand computation itself
    glb = write_glb(tmp_path / "h.glb", header, blob)
    for path in (glb, write_gltf(tmp_path / "h.gltf", header, blob, "h.bin")):
        scene = load_scene(path)
        assert scene.object_names() == ["child"]
        np.testing.assert_allclose(scene.triangles()[0], expected, atol=1e-6)


def test_matrix_node_and_mirror_keeps_front_faces(tmp_path):
    mirror = np.diag([1.0, 1.0, -1.0, 1.0])
    mirror[:3, 3] = [0, 0, 5]
    nodes = [{"name": "m", "matrix": mirror.T.reshape(-1).tolist(), "mesh": 0}]
    header, blob = gltf_parts(one_triangle(), nodes)
    scene = load_scene(write_glb(tmp_path / "m.glb", header, blob))
    tri = scene.triangles()[0]
    np.testing.assert_allclose(sorted(map(tuple, tri)), sorted([(0, 0, 5), (1, 0, 5), (0, 1, 5)]))
    normal = np.cross(tri[1] - tri[0], tri[2] - tri[0])
    # the local triangle faces +z; mirrored in z it must face -z
    assert normal[2] < 0


def test_names_fallbacks_duplicates_and_instancing(tmp_path):
    meshes = [
        [dict(positions=TRI, indices=[0, 1, 2])],
        [dict(positions=TRI, indices=[0, 1, 2]), dict(positions=TRI, indices=[0, 2, 1])],
        [dict(positions=TRI, indices=[0, 1, 2])],
    ]
    nodes = [
        {"name": "wheel", "mesh": 0, "translation": [10, 0, 0]},
        {"name": "wheel", "mesh": 0, "translation": [20, 0, 0]},  # same name, same mesh
        {"mesh": 1},  # no node name: mesh name; two primitives
        {"mesh": 2},  # neither: node<i>
        {"name": "wheel#2", "mesh": 2, "translation": [0, 9, 0]},  # collides with a generated suffix
    ]
    header, blob = gltf_parts(meshes, nodes)
    header["meshes"][1]["name"] = "body"
    path = write_glb(tmp_path / "n.glb", header, blob)
    scene = load_scene(path)
    names = scene.object_names()
    assert names == ["wheel", "wheel#3", "body", "body#2", "node3", "wheel#2"]
    xs = [scene.triangles()[o.first_face][:, 0].min() for o in scene.objects[:2]]
    assert xs == [10, 20]
    assert [o.id for o in scene.objects] == list(range(6))
    for o in scene.objects:
        assert (scene.face_object[o.first_face : o.first_face + o.face_count] == o.id).all()
    assert scene.vertices.dtype == np.float64 and scene.faces.dtype == np.int64
    assert scene.face_object.dtype == np.int32
    assert load_scene(path).object_names() == names


def test_gltf_materials(tmp_path):
    materials = [
        {"pbrMetallicRoughness": {"baseColorFactor": [0.2, 0.4, 0.6, 0.3]}, "alphaMode": "BLEND"},
        {"pbrMetallicRoughness": {"baseColorFactor": [1, 0, 0, 0.4]}, "alphaMode": "MASK"},
        {"pbrMetallicRoughness": {"baseColorFactor": [1, 0, 0, 0.4]}, "alphaMode": "MASK",
         "alphaCutoff": 0.3},
        {"pbrMetallicRoughness": {"baseColorFactor": [0, 1, 0, 0.2]}},  # OPAQUE ignores alpha
    ]
    meshes = [[dict(positions=TRI, indices=[0, 1, 2], material=i)] for i in range(4)]
    meshes.append([dict(positions=TRI, indices=[0, 1, 2])])  # no material: spec default, white
    nodes = [{"name": f"n{i}", "mesh": i} for i in range(5)]
    header, blob = gltf_parts(meshes, nodes, materials=materials)
    scene = load_scene(write_gltf(tmp_path / "mat.gltf", header, blob))
    got = [(o.alpha_mode, o.opacity) for o in scene.objects]
    assert got == [("BLEND", 0.3), ("MASK", 0.0), ("MASK", 1.0), ("OPAQUE", 1.0), ("OPAQUE", 1.0)]
    assert scene.objects[0].base_color == pytest.approx((0.2, 0.4, 0.6, 0.3))
    assert scene.objects[4].base_color == (1.0, 1.0, 1.0, 1.0)


def test_points_and_lines_are_skipped_with_a_warning(tmp_path):
    meshes = [
        [dict(positions=TRI, indices=[0, 1, 2])],
        [dict(positions=TRI, mode=0)],  # POINTS
        [dict(positions=TRI, indices=[0, 1, 1, 2], mode=1)],  # LINES
        [dict(positions=TRI, mode=6)],  # TRIANGLE_FAN: read (one triangle)
        [dict(positions=TRI, indices=[0, 1], mode=6)],  # a fan of 2 vertices: no triangle
        [dict(positions=TRI, indices=[0, 1, 2], mode=2)],  # LINE_LOOP: skipped
    ]
    nodes = [{"name": f"n{i}", "mesh": i} for i in range(6)]
    header, blob = gltf_parts(meshes, nodes)
    scene = load_scene(write_glb(tmp_path / "mixed.glb", header, blob))
    assert scene.object_names() == ["n0", "n3"]
    text = " | ".join(scene.warnings)
    assert "point cloud" in text and "line set" in text
    assert "skipped 1 TRIANGLE_FAN primitive of fewer than 3 vertices (no triangle)" in text
    assert "skipped 1 LINE_LOOP primitive (only triangles, strips and fans are read)" in text


def test_zero_area_triangles_are_kept_and_counted(tmp_path):
    v = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0]]
    header, blob = gltf_parts([[dict(positions=v, indices=[0, 1, 2, 0, 1, 3, 2, 2, 1])]], [{"mesh": 0}])
    scene = load_scene(write_glb(tmp_path / "z.glb", header, blob))
    assert scene.triangle_count == 3
    assert any("2 zero-area triangles" in w for w in scene.warnings), scene.warnings


def test_watertight_flag(tmp_path):
    v, f = tetra()
    # the closed tetrahedron, the same with its vertices split per face (closed after merging),
    # one with a face missing
    split_v = np.asarray(v, float)[np.asarray(f)].reshape(-1, 3)
    # two closed tetrahedra sharing one edge: that edge has four triangles, so not watertight
    pair_v = np.vstack([v, -np.asarray(v, float)[1:3]])  # (0,0,0) (1,0,0) (0,1,0) (0,0,1) (-1,0,0) (0,-1,0)
    pair_f = np.vstack([f, [[0, 4, 5], [0, 3, 4], [0, 5, 3], [3, 5, 4]]])
    meshes = [
        [dict(positions=v, indices=np.ravel(f))],
        [dict(positions=split_v, indices=np.arange(12))],
        [dict(positions=v, indices=np.ravel(f[:3]))],
        [dict(positions=pair_v, indices=np.ravel(pair_f))],
    ]
    names = ["closed", "split", "open", "bowtie"]
    header, blob = gltf_parts(meshes, [{"name": n, "mesh": i} for i, n in enumerate(names)])
    path = write_glb(tmp_path / "w.glb", header, blob)
    scene = load_scene(path)
    assert [o.watertight for o in scene.objects] == [True, True, False, False]
    for o in scene.objects:
        mesh = object_mesh(scene, o)
        mesh.merge_vertices()
        assert mesh.is_watertight == o.watertight
    assert not any(o.watertight for o in load_scene(path, compute_watertight=False).objects)


def test_normalized_integer_positions(tmp_path):
    """KHR_mesh_quantization: int16 normalized positions are divided by 32767, then the node scale."""
    header, blob = gltf_parts(one_triangle(), [{"name": "q", "mesh": 0, "scale": [2, 2, 2]}])
    quantized = np.array([[0, 0, 0], [32767, 0, 0], [0, -32767, 0]], "<i2")
    ints = quantized.tobytes() + b"\0\0"  # 18 bytes, padded to 4
    header["bufferViews"][0] = {"buffer": 0, "byteOffset": len(blob), "byteLength": 18}
    header["accessors"][0].update(componentType=5122, normalized=True, min=[0, -32767, 0], max=[32767, 0, 0])
    blob = blob + ints
    header["buffers"][0]["byteLength"] = len(blob)
    header["extensionsUsed"] = header["extensionsRequired"] = ["KHR_mesh_quantization"]
    scene = load_scene(write_glb(tmp_path / "q.glb", header, blob))
    np.testing.assert_allclose(scene.triangles()[0], [[0, 0, 0], [2, 0, 0], [0, -2, 0]], atol=1e-12)


def test_textures_are_not_read(tmp_path):
    header, blob = gltf_parts(one_triangle(material=0), [{"mesh": 0}])
    header["images"] = [{"uri": "missing.png"}]
    header["textures"] = [{"source": 0}]
    header["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]
    scene = load_scene(write_gltf(tmp_path / "t.gltf", header, blob, "t.bin"))
    assert scene.triangle_count == 1


def test_percent_encoded_buffer_name(tmp_path):
    header, blob = gltf_parts(one_triangle(), [{"mesh": 0}])
    write_gltf(tmp_path / "p.gltf", header, blob, "my data.bin")
    doc = json.loads((tmp_path / "p.gltf").read_text())
    doc["buffers"][0]["uri"] = "my%20data.bin"
    (tmp_path / "p.gltf").write_text(json.dumps(doc))
    assert load_scene(tmp_path / "p.gltf").triangle_count == 1


# -- generated OBJ / PLY -------------------------------------------------------------------------

OBJ_TWO = """mtllib two.mtl
o boxA
v 0 0 0
v 1 0 0
v 0 1 0
v 0 0 1
usemtl red
f 1 2 3
f 1 2 4
o glassB
v 2 0 0
v 3 0 0
v 2 1 0
usemtl glass
f 5 6 7
"""


def test_obj_objects_and_mtl_opacity(tmp_path):
    (tmp_path / "two.mtl").write_text("newmtl red\nKd 1 0 0\n\nnewmtl glass\nKd 0.2 0.4 0.6\nd 0.3\n")
    (tmp_path / "two.obj").write_text(OBJ_TWO)
    scene = load_scene(tmp_path / "two.obj")
    assert scene.object_names() == ["boxA", "glassB"]
    box, glass = scene.objects
    assert (box.face_count, glass.face_count) == (2, 1)
    assert glass.opacity == pytest.approx(0.3) and glass.alpha_mode == "BLEND"
    assert glass.base_color == pytest.approx((0.2, 0.4, 0.6, 0.3))
    assert box.opacity == 1.0 and box.alpha_mode == "OPAQUE" and box.base_color[:3] == (1.0, 0.0, 0.0)
    # the glass triangle is the one at x >= 2
    assert scene.triangles()[glass.first_face][:, 0].min() == 2.0


def test_obj_tr_and_multi_material_object(tmp_path):
    (tmp_path / "m.mtl").write_text("newmtl a\nKd 1 1 1\nnewmtl b\nKd 0 0 1\nTr 0.25\n")
    (tmp_path / "m.obj").write_text(
        "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\no thing\nusemtl a\nf 1 2 3\nusemtl b\nf 1 2 4\n"
    )
    scene = load_scene(tmp_path / "m.obj")
    assert scene.object_names() == ["thing", "thing#2"]
    assert [o.opacity for o in scene.objects] == [1.0, pytest.approx(0.75)]


def test_obj_groups_and_unnamed(tmp_path):
    (tmp_path / "g.obj").write_text(
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\ng first\nf 1 2 3\ng second\nf 1 2 4\n"
    )
    assert load_scene(tmp_path / "g.obj").object_names() == ["first", "second"]
    (tmp_path / "plain.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    scene = load_scene(tmp_path / "plain.obj")
    assert scene.object_names() == ["plain"]
    assert scene.objects[0].base_color == (0.8, 0.8, 0.8, 1.0)


def test_obj_latin1_names(tmp_path):
    text = "# exportiert\no W\u00fcrfel\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"
    (tmp_path / "w.obj").write_bytes(text.encode("latin-1"))
    assert load_scene(tmp_path / "w.obj").object_names() == ["W\u00fcrfel"]


def test_obj_mtllib_outside_folder_is_ignored(tmp_path):
    (tmp_path / "secret.mtl").write_text("newmtl red\nd 0.1\n")
    sub = tmp_path / "sub"
    sub.mkdir()
    (sub / "x.obj").write_text("mtllib ../secret.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl red\nf 1 2 3\n")
    scene = load_scene(sub / "x.obj")
    assert scene.objects[0].opacity == 1.0
    assert any("outside" in w for w in scene.warnings)
    assert load_scene(sub / "x.obj", allow_external_uris=True).objects[0].opacity == pytest.approx(0.1)


def test_ply(tmp_path):
    v, f = tetra()
    text = "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
    text += "element face 4\nproperty list uchar int vertex_indices\nend_header\n"
    text += "".join(f"{a} {b} {c}\n" for a, b, c in v) + "".join(f"3 {a} {b} {c}\n" for a, b, c in f)
    (tmp_path / "tet.ply").write_text(text)
    scene = load_scene(tmp_path / "tet.ply")
    assert scene.object_names() == ["tet"]
    expected = np.asarray(v, float)[np.asarray(f)]
    np.testing.assert_array_equal(canonical(scene.triangles()), canonical(expected))
    assert scene.objects[0].watertight


# -- refusals ----------------------------------------------------------------------------------------


def test_missing_directory_and_unknown_extension(tmp_path):
    raises(tmp_path / "nope.glb", "not found")
    (tmp_path / "folder.glb").mkdir()
    raises(tmp_path / "folder.glb", "is a folder, not a scene file")
    (tmp_path / "mesh.xyz").write_text("1 2 3\n")
    raises(tmp_path / "mesh.xyz", "unknown scene format '.xyz' (known: .glb, .gltf, .obj, .off, .ply, .stl)")


def test_unreadable_file(tmp_path, monkeypatch):
    path = tmp_path / "locked.obj"
    path.write_text("v 0 0 0\n")
    if os.geteuid() != 0:
        path.chmod(0)
        raises(path, "permission denied")
        path.chmod(0o644)

    # root reads anything: simulate the refusal the OS would give
    def deny(self):
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "read_bytes", deny)
    raises(path, "permission denied")


def test_truncated_glb(tmp_path):
    header, blob = gltf_parts(one_triangle(), [{"mesh": 0}])
    data = write_glb(tmp_path / "ok.glb", header, blob).read_bytes()
    for cut in (5, 12, 30, len(data) - 4):
        (tmp_path / "cut.glb").write_bytes(data[:cut])
        raises(tmp_path / "cut.glb", "truncated .glb")
    (tmp_path / "junk.glb").write_bytes(b"PK\x03\x04" + bytes(40))
    raises(tmp_path / "junk.glb", "not a .glb file")


def test_invalid_json(tmp_path):
    (tmp_path / "bad.gltf").write_text('{"asset": {"version": "2.0"}, "nodes": [')
    raises(tmp_path / "bad.gltf", "invalid JSON")
    (tmp_path / "list.gltf").write_text("[1, 2]")
    raises(tmp_path / "list.gltf", "not an object")
    (tmp_path / "v1.gltf").write_text('{"asset": {"version": "1.0"}}')
    raises(tmp_path / "v1.gltf", "version 1.0")


def test_missing_and_short_bin(tmp_path):
    header, blob = gltf_parts(one_triangle(), [{"mesh": 0}])
    path = write_gltf(tmp_path / "s.gltf", header, blob, "s.bin")
    (tmp_path / "s.bin").write_bytes(blob[:-8])
    raises(path, "has 40 bytes, but byteLength says 48")
    (tmp_path / "s.bin").unlink()
    raises(path, "buffer 0 file 's.bin' not found")


def test_accessor_past_its_buffer_view(tmp_path):
    header, blob = gltf_parts(one_triangle(), [{"mesh": 0}])
    header["accessors"][0]["count"] = 4  # 4 positions in a 36-byte view
    raises(write_glb(tmp_path / "a.glb", header, blob), "past the end of bufferView 0")
    header, blob = gltf_parts(one_triangle(), [{"mesh": 0}])
    header["bufferViews"][1]["byteLength"] = 100
    raises(write_glb(tmp_path / "v.glb", header, blob), "runs past the end of buffer 0")


def test_non_finite_vertices(tmp_path):
    positions = [[0, 0, 0], [np.nan, 0, 0], [0, np.inf, 0]]
    header, blob = gltf_parts([[dict(positions=positions, indices=[0, 1, 2])]], [{"mesh": 0}])
    raises(write_glb(tmp_path / "nan.glb", header, blob), "2 vertices are not finite")
    (tmp_path / "nan.obj").write_text("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n")
    raises(tmp_path / "nan.obj", "1 vertices are not finite")


def test_no_triangles(tmp_path):
    (tmp_path / "points.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    raises(tmp_path / "points.obj", "no triangles")
    header, blob = gltf_parts([[dict(positions=TRI, mode=0)]], [{"mesh": 0}])
    msg = raises(write_glb(tmp_path / "points.glb", header, blob), "no triangles")
    assert "point cloud" in msg
    (tmp_path / "empty.obj").write_text("# nothing\n")
    raises(tmp_path / "empty.obj", "no triangles")


def test_out_of_range_indices(tmp_path):
    header, blob = gltf_parts([[dict(positions=TRI, indices=[0, 1, 7])]], [{"mesh": 0}])
    raises(write_glb(tmp_path / "idx.glb", header, blob), "out of range")
    (tmp_path / "idx.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n")
    raises(tmp_path / "idx.obj", "out of range")
    text = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
    text += "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
    text += "0 0 0\n1 0 0\n0 1 0\n3 0 1 5\n"
    (tmp_path / "idx.ply").write_text(text)
    raises(tmp_path / "idx.ply", "out of range")


@pytest.mark.parametrize(
    "uri, phrase",
    [
        ("../outside.bin", "resolves outside the scene's folder"),
        ("sub/../../outside.bin", "resolves outside the scene's folder"),
        ("%2e%2e/outside.bin", "resolves outside the scene's folder"),
        ("..\\outside.bin", "resolves outside the scene's folder"),
        ("/etc/passwd", "is an absolute path"),
        ("http://example.com/x.bin", "has a scheme ('http:')"),
        ("file:///etc/passwd", "has a scheme ('file:')"),
        ("//server/share/x.bin", "network path"),
    ],
)
def test_hostile_buffer_uris(tmp_path, uri, phrase):
    header, blob = gltf_parts(one_triangle(), [{"mesh": 0}])
    (tmp_path / "outside.bin").write_bytes(blob)
    folder = tmp_path / "scene"
    folder.mkdir()
    header["buffers"][0]["uri"] = uri
    (folder / "x.gltf").write_text(json.dumps(header))
    raises(folder / "x.gltf", phrase)
    # the same refusal in a .glb's JSON chunk
    raises(write_glb(folder / "x.glb", header, blob), phrase)


def test_hostile_image_uri(tmp_path):
    header, blob = gltf_parts(one_triangle(), [{"mesh": 0}])
    header["images"] = [{"uri": "https://example.com/t.png"}]
    raises(write_glb(tmp_path / "img.glb", header, blob), "image 0 uri")


def test_allow_external_uris_lifts_only_the_folder_rule(tmp_path):
    header, blob = gltf_parts(one_triangle(), [{"mesh": 0}])
    (tmp_path / "outside.bin").write_bytes(blob)
    folder = tmp_path / "scene"
    folder.mkdir()
    for uri in ("../outside.bin", str(tmp_path / "outside.bin")):
        header["buffers"][0]["uri"] = uri
        (folder / "x.gltf").write_text(json.dumps(header))
        assert load_scene(folder / "x.gltf", allow_external_uris=True).triangle_count == 1
    header["buffers"][0]["uri"] = (tmp_path / "outside.bin").as_uri()
    (folder / "x.gltf").write_text(json.dumps(header))
    raises(folder / "x.gltf", "has a scheme ('file:')", allow_external_uris=True)


def test_mangled_files_only_ever_raise_scene_error(tmp_path):
    """Damage to a valid .glb and .gltf: a Scene or a one-line SceneError, never anything else.

    Three kinds of damage: random bytes anywhere, a digit of the JSON replaced (the JSON stays
    valid, so counts, offsets and indices change), and truncation.
    """
    v, f = tetra()
    header, blob = gltf_parts([[dict(positions=v, indices=np.ravel(f))]], [{"name": "t", "mesh": 0}])
    glb = write_glb(tmp_path / "ok.glb", header, blob).read_bytes()
    gltf = write_gltf(tmp_path / "ok.gltf", header, blob).read_bytes()
    rng = np.random.default_rng(7)
    outcomes = {"loaded": 0, "refused": 0}
    for name, data in (("m.glb", glb), ("m.gltf", gltf)):
        digits = [i for i, b in enumerate(data[:2000]) if chr(b).isdigit()]
        for trial in range(300):
            raw = bytearray(data)
            kind = trial % 3
            if kind == 0:
                for i in rng.integers(0, len(raw), size=rng.integers(1, 4)):
                    raw[i] = int(rng.integers(0, 256))
            elif kind == 1:
                for i in rng.choice(digits, size=rng.integers(1, 3)):
                    raw[i] = ord(str(rng.integers(0, 10)))
            else:
                raw = raw[: rng.integers(0, len(raw))]
            (tmp_path / name).write_bytes(bytes(raw))
            try:
                load_scene(tmp_path / name)
                outcomes["loaded"] += 1
            except SceneError as exc:
                assert "\n" not in str(exc)
                outcomes["refused"] += 1
    assert outcomes["refused"] > 100 and outcomes["loaded"] > 10, outcomes


def test_wrong_json_types_raise_scene_error(tmp_path):
    header, blob = gltf_parts(one_triangle(), [{"mesh": 0}])
    mutations = [
        ("nodes", 5),
        ("accessors", [{"count": "three"}]),
        ("bufferViews", [{"buffer": 3, "byteLength": 4}]),
        ("meshes", [{"primitives": [{"attributes": {}}]}]),
        ("meshes", [{"primitives": [{"attributes": {"POSITION": 99}}]}]),
        ("scenes", [{"nodes": [42]}]),
        ("buffers", [{"byteLength": -1}]),
    ]
    for key, value in mutations:
        bad = json.loads(json.dumps(header))
        bad[key] = value
        raises(write_glb(tmp_path / "t.glb", bad, blob), "t.glb")


# -- the committed bad files (tests/data/bad, see tests/data/README.md) ---------------------------


@pytest.mark.parametrize(
    "name, phrase",
    [
        ("truncated.glb", "truncated .glb"),
        ("invalid_json.gltf", "invalid JSON"),
        ("short_bin.gltf", "byteLength says"),
        ("missing_bin.gltf", "not found"),
        ("outside_uri.gltf", "resolves outside the scene's folder"),
        ("http_uri.gltf", "has a scheme ('http:')"),
        ("nan_vertex.obj", "vertices are not finite"),
        ("only_vertices.obj", "no triangles"),
        ("index_out_of_range.obj", "out of range"),
        ("index_out_of_range.ply", "out of range"),
    ],
)
def test_committed_bad_files(name, phrase):
    raises(BAD / name, phrase)
