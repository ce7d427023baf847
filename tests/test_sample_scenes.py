"""The committed sample scenes: what they contain, and that generate.py reproduces them.

Oracles are independent of the generator: the glTF JSON is parsed here, the OBJ is parsed here,
volumes come from the divergence theorem, transforms are composed with scipy, and shadows are
counted by projecting triangles in numpy.
"""
from __future__ import annotations

import json
import re
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

SAMPLES = Path(__file__).resolve().parents[1] / "sample_scenes"
OUTPUTS = ["tree.glb", "creature.obj", "creature.mtl", "room.gltf", "room.bin"]


# --------------------------------------------------------------------------------------------
# helpers (the oracles)


def read_glb_json(path: Path) -> dict:
    data = path.read_bytes()
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    assert magic == b"glTF" and version == 2 and length == len(data)
    chunk_len, chunk_type = struct.unpack_from("<I4s", data, 12)
    assert chunk_type == b"JSON"
    return json.loads(data[20:20 + chunk_len])


def node_matrix(node: dict) -> np.ndarray:
    """(4, 4) local transform of a glTF node, T * R * S, or its column-major matrix."""
    if "matrix" in node:
        return np.asarray(node["matrix"], dtype=np.float64).reshape(4, 4).T
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(node.get("rotation", [0, 0, 0, 1])).as_matrix()
    m[:3, :3] = m[:3, :3] * np.asarray(node.get("scale", [1, 1, 1]))  # scales the columns
    m[:3, 3] = node.get("translation", [0, 0, 0])
    return m


def world_matrices(doc: dict) -> dict[str, np.ndarray]:
    """World transform of every named node, walking the scene's node tree."""
    out: dict[str, np.ndarray] = {}

    def walk(index: int, parent: np.ndarray) -> None:
        node = doc["nodes"][index]
        world = parent @ node_matrix(node)
        out[node["name"]] = world
        for child in node.get("children", []):
            walk(child, world)

    for root in doc["scenes"][doc.get("scene", 0)]["nodes"]:
        walk(root, np.eye(4))
    return out


def parent_of(doc: dict) -> dict[str, str]:
    names = [n["name"] for n in doc["nodes"]]
    return {names[c]: n["name"] for n in doc["nodes"] for c in n.get("children", [])}


def world_meshes(scene: trimesh.Scene) -> dict[str, trimesh.Trimesh]:
    """One world-space mesh per node name."""
    out = {}
    for node in scene.graph.nodes_geometry:
        transform, geometry = scene.graph[node]
        mesh = scene.geometry[geometry].copy()
        mesh.apply_transform(transform)
        out[node] = mesh
    return out


def divergence_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Enclosed volume: sum of signed tetrahedra (origin, a, b, c) / 6."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def parse_obj(path: Path) -> tuple[np.ndarray, np.ndarray, list[str], list[str]]:
    """Vertices, triangles (0-based), object names and comment lines of a plain OBJ."""
    vertices, faces, objects, comments = [], [], [], []
    for line in path.read_text().splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v":
            vertices.append([float(x) for x in parts[1:4]])
        elif parts[0] == "f":
            assert len(parts) == 4, "only triangles expected"
            faces.append([int(p.split("/")[0]) - 1 for p in parts[1:]])
        elif parts[0] == "o":
            objects.append(" ".join(parts[1:]))
        elif parts[0].startswith("#"):
            comments.append(line)
    return np.array(vertices), np.array(faces, dtype=np.int64), objects, comments


def shadow_layers(triangles: np.ndarray, direction, samples: np.ndarray) -> np.ndarray:
    """How many triangles each ray along ``direction`` crosses.

    triangles (F, 3, 3) world; samples (N, 2) points in the plane orthogonal to direction,
    in the basis returned by ``_basis``. Returns (N,) int counts.
    """
    e1, e2 = _basis(direction)
    t = np.stack([triangles @ e1, triangles @ e2], axis=-1)  # (F, 3, 2)
    counts = np.zeros(len(samples), dtype=np.int64)
    for start in range(0, len(samples), 64):
        p = samples[start:start + 64, None, :]  # (n, 1, 2)
        signs = []
        for i in range(3):
            a, b = t[None, :, i], t[None, :, (i + 1) % 3]
            signs.append((b[..., 0] - a[..., 0]) * (p[..., 1] - a[..., 1])
                         - (b[..., 1] - a[..., 1]) * (p[..., 0] - a[..., 0]))
        s = np.stack(signs)
        inside = np.all(s > 0, axis=0) | np.all(s < 0, axis=0)
        counts[start:start + 64] = inside.sum(axis=1)
    return counts


def _basis(direction) -> tuple[np.ndarray, np.ndarray]:
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    e1 = np.cross(d, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(d, e1)


# --------------------------------------------------------------------------------------------
# the folder as a whole


def test_all_outputs_committed_and_small():
    sizes = {name: (SAMPLES / name).stat().st_size for name in OUTPUTS}
    assert all(size > 0 for size in sizes.values())
    total = sum(p.stat().st_size for p in SAMPLES.rglob("*") if p.is_file()
                and "__pycache__" not in p.parts)
    assert total < 5 * 1024 * 1024


def test_generate_reproduces_committed_bytes(tmp_path):
    out = tmp_path / "out"
    subprocess.run([sys.executable, str(SAMPLES / "generate.py"), str(out)], check=True,
                   timeout=120)
    assert sorted(p.name for p in out.iterdir()) == sorted(OUTPUTS)
    for name in OUTPUTS:
        assert (out / name).read_bytes() == (SAMPLES / name).read_bytes(), name


def test_readme_explains_regeneration():
    text = (SAMPLES / "README.md").read_text()
    assert ".venv/bin/python sample_scenes/generate.py" in text
    for name in OUTPUTS:
        assert name in text


# --------------------------------------------------------------------------------------------
# tree.glb


@pytest.fixture(scope="module")
def tree():
    path = SAMPLES / "tree.glb"
    return read_glb_json(path), trimesh.load(path, force="scene")


def test_tree_names_and_counts(tree):
    doc, scene = tree
    names = {n["name"] for n in doc["nodes"]}
    expected = {"tree", "trunk", "ground"} | {f"branch_{i}" for i in range(3)} \
        | {f"leaves_{i}" for i in range(4)}
    assert expected <= names
    assert expected - {"tree"} <= set(scene.graph.nodes_geometry)
    meshes = world_meshes(scene)
    leaves = [m for n, m in meshes.items() if n.startswith("leaves_")]
    assert 2 <= len(leaves) <= 8
    leaf_faces = sum(len(m.faces) for m in leaves)
    assert 2000 * 2 <= leaf_faces <= 8000 * 2
    assert len(meshes["ground"].faces) == 2


def test_tree_leaves_are_open_two_triangle_cards(tree):
    doc, _ = tree
    for mesh in doc["meshes"]:
        if not mesh["name"].startswith("leaves_"):
            continue
        prim = mesh["primitives"][0]
        vertex_count = doc["accessors"][prim["attributes"]["POSITION"]]["count"]
        index_count = doc["accessors"][prim["indices"]]["count"]
        assert index_count == 6 * (vertex_count // 4) and vertex_count % 4 == 0


def test_tree_materials_blend_leaves_opaque_wood(tree):
    doc, scene = tree
    by_node = {n["name"]: doc["materials"][doc["meshes"][n["mesh"]]["primitives"][0]["material"]]
               for n in doc["nodes"] if "mesh" in n}
    for name, mat in by_node.items():
        alpha = mat["pbrMetallicRoughness"]["baseColorFactor"][3]
        if name.startswith("leaves_"):
            assert mat["alphaMode"] == "BLEND" and 0.3 <= alpha <= 0.7
        else:
            assert mat.get("alphaMode", "OPAQUE") == "OPAQUE" and alpha == 1.0
    # and trimesh reads the same alpha back
    for node in scene.graph.nodes_geometry:
        material = scene.geometry[scene.graph[node][1]].visual.material
        alpha = np.asarray(material.baseColorFactor, dtype=np.float64)[3] / 255.0
        if node.startswith("leaves_"):
            assert material.alphaMode == "BLEND" and alpha < 1.0
        else:
            assert alpha == 1.0


def test_tree_wood_is_closed_and_tree_is_about_four_metres(tree):
    _, scene = tree
    meshes = world_meshes(scene)
    wood = [n for n in meshes if n == "trunk" or n.startswith("branch_")]
    assert len(wood) >= 4
    for name in wood:
        assert meshes[name].is_watertight and meshes[name].is_winding_consistent, name
        assert meshes[name].volume > 0, name
    parts = np.concatenate([m.vertices for n, m in meshes.items() if n != "ground"])
    height = parts[:, 1].max() - parts[:, 1].min()
    assert 3.5 <= height <= 4.5
    ground = meshes["ground"].vertices
    assert np.ptp(ground[:, 1]) == 0.0 and ground[0, 1] <= parts[:, 1].min() + 1e-6
    # the ground reaches past the crown on every side
    assert (ground[:, [0, 2]].min(axis=0) < parts[:, [0, 2]].min(axis=0) - 1.0).all()
    assert (ground[:, [0, 2]].max(axis=0) > parts[:, [0, 2]].max(axis=0) + 1.0).all()


@pytest.mark.parametrize("direction", [(0.0, -1.0, 0.0), (-0.4, -1.0, -0.3)])
def test_tree_casts_layered_shadows(tree, direction):
    _, scene = tree
    meshes = world_meshes(scene)
    names = sorted(n for n in meshes if n.startswith("leaves_"))
    triangles = np.concatenate([meshes[n].triangles for n in names])
    owner = np.concatenate([np.full(len(meshes[n].faces), i) for i, n in enumerate(names)])
    e1, e2 = _basis(direction)
    flat = np.stack([triangles.reshape(-1, 3) @ e1, triangles.reshape(-1, 3) @ e2], axis=1)
    lo, hi = flat.min(axis=0), flat.max(axis=0)
    # samples over the middle of the crown's shadow
    g = np.linspace(0.3, 0.7, 24)
    samples = lo + (hi - lo) * np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    layers = shadow_layers(triangles, direction, samples)
    assert (layers >= 1).mean() > 0.6  # most of the crown's shadow is shadow
    assert (layers >= 2).mean() > 0.3  # and much of it is more than one leaf deep
    assert (layers == 0).any()  # with gaps, so the layers can be told apart
    # the layers come from different leaf meshes, not one mesh folded on itself
    per_mesh = np.stack([shadow_layers(triangles[owner == i], direction, samples)
                         for i in range(len(names))])
    assert ((per_mesh > 0).sum(axis=0) >= 2).mean() > 0.2
    # and the shadow falls on the ground quad
    crown = triangles.reshape(-1, 3).mean(axis=0)
    d = np.asarray(direction) / np.linalg.norm(direction)
    hit = crown + d * (0.0 - crown[1]) / d[1]
    ground = meshes["ground"].vertices
    assert (ground[:, [0, 2]].min(axis=0) < hit[[0, 2]]).all()
    assert (hit[[0, 2]] < ground[:, [0, 2]].max(axis=0)).all()


# --------------------------------------------------------------------------------------------
# creature.obj


@pytest.fixture(scope="module")
def creature():
    return parse_obj(SAMPLES / "creature.obj")


def test_creature_is_one_named_object(creature):
    vertices, faces, objects, _ = creature
    assert objects == ["creature"]
    assert 5000 <= len(faces) <= 50000
    scene = trimesh.load(SAMPLES / "creature.obj", force="scene")
    assert list(scene.geometry) == ["creature"]
    assert len(scene.geometry["creature"].faces) == len(faces)


def test_creature_closed_and_consistently_wound(creature):
    vertices, faces, _, _ = creature
    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    # each directed edge once, its reverse once: closed, manifold, consistently wound
    assert len(np.unique(directed, axis=0)) == len(directed)
    undirected, counts = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
    assert (counts == 2).all()
    assert len(vertices) - len(undirected) + len(faces) == 2  # Euler: a sphere
    mesh = trimesh.load(SAMPLES / "creature.obj", force="mesh")
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.is_volume


def test_creature_volume_matches_divergence_theorem(creature):
    vertices, faces, _, _ = creature
    volume = divergence_volume(vertices, faces)
    assert volume > 0
    mesh = trimesh.load(SAMPLES / "creature.obj", force="mesh")
    assert mesh.volume == pytest.approx(volume, rel=1e-9)
    # the same volume about another origin (a closed surface's volume does not depend on it)
    assert divergence_volume(vertices - [3.0, -2.0, 5.0], faces) == pytest.approx(volume, rel=1e-9)
    # between the balls through its nearest and farthest vertex from the star centre
    centre = star_centre(creature)
    r = np.linalg.norm(vertices - centre, axis=1)
    assert 4 / 3 * np.pi * r.min() ** 3 < volume < 4 / 3 * np.pi * r.max() ** 3


def star_centre(creature) -> np.ndarray:
    comments = creature[3]
    match = next(re.search(r"star-shaped about \(([-\d.]+) ([-\d.]+) ([-\d.]+)\)", c)
                 for c in comments if "star-shaped" in c)
    return np.array([float(x) for x in match.groups()])


def test_creature_is_star_shaped_so_cannot_self_intersect(creature):
    vertices, faces, _, _ = creature
    a, b, c = (vertices[faces[:, i]] - star_centre(creature) for i in range(3))
    # every face looks away from the centre ...
    triple = np.einsum("ij,ij->i", a, np.cross(b, c))
    assert (triple > 0).all()
    # ... and their solid angles (Van Oosterom & Strackee) add up to exactly one sphere, so
    # every ray from the centre crosses the surface once: no face overlaps another
    la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
    denom = (la * lb * lc + np.einsum("ij,ij->i", a, b) * lc
             + np.einsum("ij,ij->i", a, c) * lb + np.einsum("ij,ij->i", b, c) * la)
    omega = 2.0 * np.arctan2(triple, denom)
    assert (omega > 0).all()
    assert omega.sum() == pytest.approx(4.0 * np.pi, rel=1e-9)


# --------------------------------------------------------------------------------------------
# room.gltf + room.bin


@pytest.fixture(scope="module")
def room():
    path = SAMPLES / "room.gltf"
    return json.loads(path.read_text()), trimesh.load(path, force="scene")


ROOM_RECEIVERS = ["floor", "wall_back", "wall_left"]
ROOM_CASTERS = ["table", "chair", "lamp", "crate_0", "crate_1", "crate_2", "balloon", "satellite"]


def test_room_refers_to_external_bin(room, tmp_path):
    doc, _ = room
    assert doc["buffers"] == [{"uri": "room.bin",
                               "byteLength": (SAMPLES / "room.bin").stat().st_size}]
    assert "data:" not in (SAMPLES / "room.gltf").read_text()
    for view in doc["bufferViews"]:
        assert view["byteOffset"] + view["byteLength"] <= doc["buffers"][0]["byteLength"]
    # without its .bin beside it the .gltf cannot be read
    shutil.copy(SAMPLES / "room.gltf", tmp_path / "room.gltf")
    with pytest.raises(FileNotFoundError, match="room.bin"):
        trimesh.load(tmp_path / "room.gltf", force="scene")


def test_room_names_and_counts(room):
    _, scene = room
    meshes = world_meshes(scene)
    assert set(ROOM_RECEIVERS + ROOM_CASTERS) <= set(meshes)
    assert 200 <= sum(len(m.faces) for m in meshes.values()) <= 20000
    for name in ROOM_RECEIVERS + ROOM_CASTERS:
        m = meshes[name]
        assert m.is_watertight and m.is_winding_consistent and m.volume > 0, name


def test_room_hierarchy_and_transforms_survive(room):
    doc, scene = room
    parents = parent_of(doc)
    assert parents["lamp"] == "table" and parents["table"] == "furniture"
    assert parents["furniture"] == "room" and parents["crate_0"] == "crates"
    by_name = {n["name"]: n for n in doc["nodes"]}
    for name in ["room", "furniture", "crates"]:
        assert "mesh" not in by_name[name] and {"translation", "rotation", "scale"} & set(by_name[name])
    assert "scale" in by_name["crates"] and "rotation" in by_name["room"]
    # the crates are instances of one mesh
    assert len({by_name[f"crate_{i}"]["mesh"] for i in range(4)}) == 1
    expected = world_matrices(doc)
    for node in scene.graph.nodes_geometry:
        np.testing.assert_allclose(scene.graph[node][0], expected[node], atol=1e-9)
    # the world frame is not the local one: the parents really move things
    assert not np.allclose(expected["lamp"], np.eye(4))
    assert not np.allclose(expected["crate_2"][:3, :3], np.eye(3))


def test_room_has_far_casters_to_cull(room):
    _, scene = room
    meshes = world_meshes(scene)
    floor = meshes["floor"].bounds
    top = max(meshes[n].bounds[1, 1] for n in ROOM_RECEIVERS)
    balloon = meshes["balloon"].bounds
    assert balloon[0, 1] > top + 2.0  # high above everything
    outside_x = balloon[0, 0] > floor[1, 0] or balloon[1, 0] < floor[0, 0]
    outside_z = balloon[0, 2] > floor[1, 2] or balloon[1, 2] < floor[0, 2]
    assert outside_x or outside_z  # and not over the room's footprint
    satellite = meshes["satellite"].bounds
    assert satellite[0, 1] > top + 2.0
    assert satellite[1, 0] < floor[0, 0] and satellite[1, 2] < floor[0, 2]  # behind the room's corner
    # yet both stay near: the scene's box is the room's, a few metres across (issue 15, item 7)
    everything = np.array([m.bounds for m in meshes.values()])
    assert (everything[:, 1].max(axis=0) - everything[:, 0].min(axis=0)).max() < 15.0
    # while the furniture stands on the floor, inside its footprint
    for name in ["table", "chair", "crate_0"]:
        b = meshes[name].bounds
        assert abs(b[0, 1] - floor[1, 1]) < 1e-4, name
        assert (b[0, [0, 2]] > floor[0, [0, 2]]).all() and (b[1, [0, 2]] < floor[1, [0, 2]]).all()
