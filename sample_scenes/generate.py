"""Write the sample scenes: ``tree.glb``, ``creature.obj`` (+ ``creature.mtl``), ``room.gltf`` + ``room.bin``.

Usage::

    .venv/bin/python sample_scenes/generate.py [OUTPUT_DIR]

OUTPUT_DIR defaults to the folder this script lives in. Every random choice comes from a fixed
seed, and the files carry no timestamps, so two runs write byte-identical files.

The glTF JSON is built here rather than through trimesh's exporter: that keeps node names,
TRS transforms, instanced meshes and alphaMode exactly as written, and keeps the bytes from
changing when trimesh's exporter changes. trimesh (and numpy) are the only dependencies; trimesh
is used to check the meshes before anything is written.

Units are metres, +Y is up (glTF convention; the OBJ follows it too).
"""
from __future__ import annotations

import json
import math
import struct
import sys
from pathlib import Path

import numpy as np
import trimesh

HERE = Path(__file__).resolve().parent

# Coordinates are snapped to a micrometre before they are stored: a last-bit difference in
# sin/cos between numpy builds then cannot change the bytes (it would have to straddle a
# rounding boundary), which keeps the committed files reproducible.
_QUANTUM_DECIMALS = 6

GENERATOR = "slicemap sample_scenes/generate.py"


# --------------------------------------------------------------------------------------------
# random numbers: only Generator.random() (uniform doubles), whose stream is the most stable
# part of numpy's Generator API; every other distribution is derived here.


def _uniform(rng: np.random.Generator, low: float, high: float, size: int) -> np.ndarray:
    return low + (high - low) * rng.random(size)


def _gaussian(rng: np.random.Generator, size: int) -> np.ndarray:
    """(size,) standard normal samples by Box-Muller."""
    u1 = 1.0 - rng.random(size)  # (0, 1]: log stays finite
    u2 = rng.random(size)
    return np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _q(values, decimals: int = _QUANTUM_DECIMALS) -> list[float]:
    """Plain Python floats, rounded, with -0.0 turned into 0.0 (for JSON)."""
    out = np.round(np.asarray(values, dtype=np.float64).ravel(), decimals) + 0.0
    return [float(x) for x in out]


# --------------------------------------------------------------------------------------------
# closed primitives; every face list is wound counter-clockwise seen from outside


def box(extents, center=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """A closed axis-aligned box.

    Returns
    -------
    vertices : (8, 3) float64
    faces : (12, 3) int64
    """
    hx, hy, hz = (0.5 * float(e) for e in extents)
    corners = np.array(
        [[-hx, -hy, -hz], [hx, -hy, -hz], [hx, hy, -hz], [-hx, hy, -hz],
         [-hx, -hy, hz], [hx, -hy, hz], [hx, hy, hz], [-hx, hy, hz]]
    ) + np.asarray(center, dtype=np.float64)
    faces = np.array(
        [[0, 3, 2], [0, 2, 1],  # -z
         [4, 5, 6], [4, 6, 7],  # +z
         [0, 1, 5], [0, 5, 4],  # -y
         [3, 7, 6], [3, 6, 2],  # +y
         [0, 4, 7], [0, 7, 3],  # -x
         [1, 2, 6], [1, 6, 5]],  # +x
        dtype=np.int64,
    )
    return corners, faces


def tapered_cylinder(r0: float, r1: float, length: float, segments: int = 16,
                     base=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """A closed cylinder along +Y from ``base`` to ``base + (0, length, 0)``, radius r0 -> r1.

    Returns
    -------
    vertices : (2 * segments + 2, 3) float64
        Bottom ring, top ring, bottom centre, top centre.
    faces : (4 * segments, 3) int64
    """
    theta = 2.0 * np.pi * np.arange(segments) / segments
    ring = np.stack([np.cos(theta), np.zeros(segments), np.sin(theta)], axis=1)
    bottom = ring * [r0, 0.0, r0]
    top = ring * [r1, 0.0, r1] + [0.0, length, 0.0]
    vertices = np.concatenate([bottom, top, [[0.0, 0.0, 0.0], [0.0, length, 0.0]]])
    vertices = vertices + np.asarray(base, dtype=np.float64)
    k = np.arange(segments)
    a0, b0 = k, (k + 1) % segments  # bottom ring, this and next
    a1, b1 = a0 + segments, b0 + segments  # top ring
    c0, c1 = 2 * segments, 2 * segments + 1
    faces = np.concatenate([
        np.stack([a0, a1, b0], axis=1),
        np.stack([b0, a1, b1], axis=1),
        np.stack([np.full(segments, c0), a0, b0], axis=1),  # bottom cap faces -Y
        np.stack([np.full(segments, c1), b1, a1], axis=1),  # top cap faces +Y
    ])
    return vertices, faces.astype(np.int64)


def icosphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    """A unit icosphere (numpy only, so its vertex order never depends on a library version).

    Returns
    -------
    vertices : (10 * 4**subdivisions + 2, 3) float64
        On the unit sphere.
    faces : (20 * 4**subdivisions, 3) int64
    """
    t = (1.0 + math.sqrt(5.0)) / 2.0
    vertices = _unit(np.array(
        [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0],
         [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
         [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], dtype=np.float64))
    faces = np.array(
        [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
         [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
         [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
         [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]], dtype=np.int64)
    for _ in range(subdivisions):
        # one new vertex per unique edge; np.unique sorts, so the numbering is deterministic
        edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        unique, inverse = np.unique(edges, axis=0, return_inverse=True)
        mid = _unit(vertices[unique[:, 0]] + vertices[unique[:, 1]])
        m = (inverse.reshape(-1, 3) + len(vertices)).astype(np.int64)  # ab, bc, ca per face
        a, b, c = faces.T
        ab, bc, ca = m.T
        faces = np.concatenate([
            np.stack([a, ab, ca], axis=1), np.stack([b, bc, ab], axis=1),
            np.stack([c, ca, bc], axis=1), np.stack([ab, bc, ca], axis=1),
        ])
        vertices = np.concatenate([vertices, mid])
    return vertices, faces


def merge(*parts: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate (vertices, faces) pairs into one mesh (its components stay separate)."""
    vertices, faces, offset = [], [], 0
    for v, f in parts:
        vertices.append(v)
        faces.append(f + offset)
        offset += len(v)
    return np.concatenate(vertices), np.concatenate(faces)


def _check_closed(name: str, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Refuse to write a caster that is not a closed, outward-wound volume."""
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    if not (mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0):
        raise AssertionError(f"{name}: not a closed outward-wound mesh")


# --------------------------------------------------------------------------------------------
# transforms


def quat_axis_angle(axis, angle: float) -> list[float]:
    """glTF quaternion [x, y, z, w] for a rotation of ``angle`` radians about ``axis``."""
    axis = _unit(axis)
    s = math.sin(0.5 * angle)
    return _q([axis[0] * s, axis[1] * s, axis[2] * s, math.cos(0.5 * angle)], 9)


def quat_between(a, b) -> list[float]:
    """glTF quaternion turning direction ``a`` onto direction ``b`` (not antiparallel)."""
    a, b = _unit(a), _unit(b)
    axis = np.cross(a, b)
    angle = math.atan2(float(np.linalg.norm(axis)), float(np.dot(a, b)))
    return quat_axis_angle(axis, angle)


def quat_matrix(q) -> np.ndarray:
    """(3, 3) rotation matrix of a glTF quaternion [x, y, z, w]."""
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


# --------------------------------------------------------------------------------------------
# a minimal glTF 2.0 writer


class GltfBuilder:
    """Collects materials, meshes and nodes; writes .glb or .gltf + .bin.

    Meshes are stored as positions (float32 VEC3 with min/max) and indices (uint16 when they
    fit, else uint32), no normals: glTF viewers shade flat when NORMAL is absent, and shared
    corner vertices keep closed meshes watertight for loaders that do not merge vertices.
    """

    def __init__(self) -> None:
        self.blob = bytearray()
        self.buffer_views: list[dict] = []
        self.accessors: list[dict] = []
        self.materials: list[dict] = []
        self.meshes: list[dict] = []
        self.nodes: list[dict] = []
        self.roots: list[int] = []

    def _view(self, data: bytes, target: int) -> int:
        while len(self.blob) % 4:
            self.blob.append(0)
        self.buffer_views.append(
            {"buffer": 0, "byteOffset": len(self.blob), "byteLength": len(data), "target": target})
        self.blob.extend(data)
        return len(self.buffer_views) - 1

    def material(self, name: str, rgba, alpha_mode: str = "OPAQUE", metallic: float = 0.0,
                 roughness: float = 0.8, double_sided: bool = False) -> int:
        mat = {
            "name": name,
            "pbrMetallicRoughness": {
                "baseColorFactor": _q(rgba, 4),
                "metallicFactor": float(metallic),
                "roughnessFactor": float(roughness),
            },
        }
        mat["alphaMode"] = alpha_mode  # written even when it is the default, for clarity
        if double_sided:
            mat["doubleSided"] = True
        self.materials.append(mat)
        return len(self.materials) - 1

    def mesh(self, name: str, vertices: np.ndarray, faces: np.ndarray, material: int) -> int:
        positions = np.round(np.asarray(vertices, np.float64), _QUANTUM_DECIMALS).astype("<f4")
        faces = np.asarray(faces, dtype=np.int64)
        if len(positions) < 65536:
            indices, component = faces.astype("<u2"), 5123
        else:
            indices, component = faces.astype("<u4"), 5125
        pos_view = self._view(positions.tobytes(), 34962)
        self.accessors.append({
            "bufferView": pos_view, "componentType": 5126, "count": len(positions),
            "type": "VEC3",
            "min": [float(x) for x in positions.min(axis=0)],
            "max": [float(x) for x in positions.max(axis=0)],
        })
        pos_acc = len(self.accessors) - 1
        idx_view = self._view(indices.tobytes(), 34963)
        self.accessors.append({
            "bufferView": idx_view, "componentType": component, "count": int(indices.size),
            "type": "SCALAR",
        })
        idx_acc = len(self.accessors) - 1
        self.meshes.append({"name": name, "primitives": [
            {"attributes": {"POSITION": pos_acc}, "indices": idx_acc, "material": material,
             "mode": 4}]})
        return len(self.meshes) - 1

    def node(self, name: str, mesh: int | None = None, parent: int | None = None,
             translation=None, rotation=None, scale=None, matrix=None) -> int:
        node: dict = {"name": name}
        if mesh is not None:
            node["mesh"] = mesh
        if matrix is not None:
            node["matrix"] = _q(np.asarray(matrix, np.float64).T, 9)  # glTF is column-major
        if translation is not None:
            node["translation"] = _q(translation)
        if rotation is not None:
            node["rotation"] = [float(x) for x in rotation]
        if scale is not None:
            node["scale"] = _q(scale)
        self.nodes.append(node)
        index = len(self.nodes) - 1
        if parent is None:
            self.roots.append(index)
        else:
            self.nodes[parent].setdefault("children", []).append(index)
        return index

    def document(self, bin_uri: str | None, extras: dict | None = None) -> dict:
        buffer = {"byteLength": len(self._padded_blob())}
        if bin_uri is not None:
            buffer = {"uri": bin_uri, **buffer}
        scene = {"name": "scene", "nodes": self.roots}
        if extras:
            scene["extras"] = extras
        return {
            "asset": {"version": "2.0", "generator": GENERATOR},
            "scene": 0,
            "scenes": [scene],
            "nodes": self.nodes,
            "meshes": self.meshes,
            "materials": self.materials,
            "accessors": self.accessors,
            "bufferViews": self.buffer_views,
            "buffers": [buffer],
        }

    def _padded_blob(self) -> bytes:
        return bytes(self.blob) + b"\0" * (-len(self.blob) % 4)

    def write_glb(self, path: Path, extras: dict | None = None) -> None:
        doc = json.dumps(self.document(None, extras), separators=(",", ":")).encode("utf-8")
        doc += b" " * (-len(doc) % 4)  # the JSON chunk is padded with spaces
        blob = self._padded_blob()
        total = 12 + 8 + len(doc) + 8 + len(blob)
        with open(path, "wb") as f:
            f.write(struct.pack("<4sII", b"glTF", 2, total))
            f.write(struct.pack("<I4s", len(doc), b"JSON") + doc)
            f.write(struct.pack("<I4s", len(blob), b"BIN\0") + blob)

    def write_gltf(self, path: Path, extras: dict | None = None) -> None:
        bin_path = path.with_suffix(".bin")
        doc = json.dumps(self.document(bin_path.name, extras), indent=1) + "\n"
        path.write_bytes(doc.encode("utf-8"))
        bin_path.write_bytes(self._padded_blob())


# --------------------------------------------------------------------------------------------
# (a) tree.glb

TREE_SEED = 20240611
LEAF_MESHES = 4
LEAF_COUNT = 3200


def _leaf_cards(rng: np.random.Generator, centers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Diamond-shaped open quads (two triangles each), one per centre.

    Returns
    -------
    vertices : (4 * N, 3) float64
    faces : (2 * N, 3) int64
    """
    n = len(centers)
    # normals lean upwards, like leaves turned to the sky, so the crown shades the ground
    normal = _unit(np.stack([_gaussian(rng, n), _gaussian(rng, n) + 1.5, _gaussian(rng, n)], 1))
    helper = np.where(np.abs(normal[:, [0]]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 0.0, 1.0]])
    t1 = _unit(np.cross(normal, helper))
    t2 = np.cross(normal, t1)
    spin = _uniform(rng, 0.0, 2.0 * np.pi, n)[:, None]
    along = np.cos(spin) * t1 + np.sin(spin) * t2
    across = np.cross(normal, along)
    half_len = _uniform(rng, 0.06, 0.09, n)[:, None]
    half_wid = _uniform(rng, 0.03, 0.05, n)[:, None]
    corners = np.stack([
        centers - half_len * along, centers - half_wid * across,
        centers + half_len * along, centers + half_wid * across,
    ], axis=1).reshape(-1, 3)
    base = 4 * np.arange(n)[:, None]
    faces = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], axis=1).reshape(-1, 3)
    return corners, faces.astype(np.int64)


def build_tree() -> GltfBuilder:
    rng = np.random.default_rng(TREE_SEED)
    g = GltfBuilder()
    bark = g.material("bark", (0.36, 0.23, 0.12, 1.0), roughness=0.95)
    leaf = g.material("leaf", (0.22, 0.55, 0.16, 0.5), alpha_mode="BLEND", roughness=0.6,
                      double_sided=True)
    soil = g.material("ground", (0.45, 0.42, 0.36, 1.0), roughness=1.0)

    # the ground is a single open quad facing +Y, 12 m square, under the tree
    h = 6.0
    ground_v = np.array([[-h, 0.0, -h], [-h, 0.0, h], [h, 0.0, h], [h, 0.0, -h]])
    ground_f = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64)
    g.node("ground", g.mesh("ground", ground_v, ground_f, soil))

    # the tree root turns the whole tree about Y so that its parts are not axis-aligned
    tree = g.node("tree", rotation=quat_axis_angle((0, 1, 0), math.radians(20.0)))

    trunk_v, trunk_f = tapered_cylinder(0.17, 0.07, 2.7, segments=20)
    _check_closed("trunk", trunk_v, trunk_f)
    g.node("trunk", g.mesh("trunk", trunk_v, trunk_f, bark), parent=tree)

    # branches: each mesh is built along +Y from its own origin and placed by its node
    n_branch = 5
    tips = []
    heights = _uniform(rng, 1.25, 2.1, n_branch)
    azimuth = 2.0 * np.pi * (np.arange(n_branch) + _uniform(rng, -0.2, 0.2, n_branch)) / n_branch
    tilt = np.radians(_uniform(rng, 42.0, 58.0, n_branch))
    lengths = _uniform(rng, 1.1, 1.45, n_branch)
    for i in range(n_branch):
        direction = np.array([math.sin(tilt[i]) * math.cos(azimuth[i]), math.cos(tilt[i]),
                              math.sin(tilt[i]) * math.sin(azimuth[i])])
        rotation = quat_between((0.0, 1.0, 0.0), direction)
        translation = _q([0.0, heights[i], 0.0])
        v, f = tapered_cylinder(0.065, 0.025, float(lengths[i]), segments=12)
        _check_closed(f"branch_{i}", v, f)
        g.node(f"branch_{i}", g.mesh(f"branch_{i}", v, f, bark), parent=tree,
               translation=translation, rotation=rotation)
        tips.append(np.asarray(translation) + quat_matrix(rotation) @ [0.0, lengths[i], 0.0])
    tips = np.asarray(tips)

    # leaves: a crown ellipsoid (shell-weighted) plus clumps round the branch tips
    centre, radii = np.array([0.0, 2.9, 0.0]), np.array([1.55, 0.95, 1.55])
    n_crown = LEAF_COUNT // 2
    direction = _unit(np.stack([_gaussian(rng, n_crown) for _ in range(3)], axis=1))
    rho = np.cbrt(_uniform(rng, 0.25, 1.0, n_crown))[:, None]
    crown = centre + direction * rho * radii
    n_clump = LEAF_COUNT - n_crown
    which = np.arange(n_clump) % n_branch
    offset = 0.32 * np.stack([_gaussian(rng, n_clump) for _ in range(3)], axis=1)
    clumps = tips[which] + offset * [1.0, 0.7, 1.0]
    centers = np.concatenate([crown, clumps])
    centers[:, 1] = np.maximum(centers[:, 1], 1.3)  # no leaves hanging down to the ground
    # leaf meshes are height bands, lowest first, so each one is a layer of the crown
    order = np.argsort(centers[:, 1], kind="stable")
    for i, band in enumerate(np.array_split(order, LEAF_MESHES)):
        v, f = _leaf_cards(rng, centers[band])
        g.node(f"leaves_{i}", g.mesh(f"leaves_{i}", v, f, leaf), parent=tree)
    return g


# --------------------------------------------------------------------------------------------
# (b) creature.obj

# The surface is r(u) * u + STAR_CENTRE over the unit directions u of an icosphere, with
# r > 0 smooth. Every flat triangle then lies inside the cone that its three directions span
# from STAR_CENTRE, and those cones tile space without overlap, so the mesh cannot intersect
# itself, and each face keeps the outward winding of the icosphere face it came from.
STAR_CENTRE = (0.0, 0.6128, 0.0)  # puts the lowest foot 0.1 mm above y = 0
CREATURE_SUBDIVISIONS = 5  # 20480 triangles


def creature_radius(u: np.ndarray) -> np.ndarray:
    """Radius (N,) of the creature along unit directions u (N, 3): an ellipsoid body plus
    smooth von Mises bumps (head, ears, legs, tail, a ridge along the back)."""
    body = 1.0 / np.sqrt((u[:, 0] / 0.5) ** 2 + (u[:, 1] / 0.3) ** 2 + (u[:, 2] / 0.27) ** 2)
    bumps = [  # (direction, height in m, width in 1 - cos)
        ((0.85, 0.5, 0.0), 0.33, 0.03),  # head
        ((0.95, 0.2, 0.0), 0.12, 0.01),  # snout
        ((0.7, 0.72, 0.2), 0.22, 0.004),  # ears
        ((0.7, 0.72, -0.2), 0.22, 0.004),
        ((0.38, -0.85, 0.33), 0.4, 0.012),  # legs
        ((0.38, -0.85, -0.33), 0.4, 0.012),
        ((-0.42, -0.83, 0.33), 0.4, 0.012),
        ((-0.42, -0.83, -0.33), 0.4, 0.012),
        ((-0.92, 0.38, 0.0), 0.5, 0.004),  # tail
    ]
    for x in np.linspace(-0.5, 0.35, 6):  # ridge
        bumps.append(((x, 1.0, 0.0), 0.05, 0.004))
    r = body
    for d, height, width in bumps:
        r = r + height * np.exp((u @ _unit(d) - 1.0) / width)
    return r


def build_creature() -> tuple[np.ndarray, np.ndarray]:
    """Returns vertices (V, 3) float64 (rounded as written) and faces (F, 3) int64."""
    u, faces = icosphere(CREATURE_SUBDIVISIONS)
    vertices = u * creature_radius(u)[:, None] + STAR_CENTRE
    vertices = np.round(vertices, _QUANTUM_DECIMALS) + 0.0
    _check_closed("creature", vertices, faces)
    return vertices, faces


def write_creature(out: Path) -> None:
    vertices, faces = build_creature()
    lines = [
        "# creature: one closed, watertight, outward-wound mesh (slicemap sample scene)",
        f"# {GENERATOR}; units: metres, +Y up",
        "# star-shaped about ({:.6f} {:.6f} {:.6f})".format(*STAR_CENTRE),
        "mtllib creature.mtl",
        "o creature",
        "usemtl creature_glass",
    ]
    lines += ["v {:.6f} {:.6f} {:.6f}".format(*v) for v in vertices.tolist()]
    lines += ["f {} {} {}".format(*f) for f in (faces + 1).tolist()]
    (out / "creature.obj").write_bytes(("\n".join(lines) + "\n").encode("ascii"))
    mtl = [
        "# creature material (slicemap sample scene): clear glass for refraction tests",
        "newmtl creature_glass",
        "Ka 0.000000 0.000000 0.000000",
        "Kd 0.800000 0.900000 0.950000",
        "Ks 0.500000 0.500000 0.500000",
        "Ns 200.000000",
        "Ni 1.500000",
        "d 1.000000",
        "illum 7",
    ]
    (out / "creature.mtl").write_bytes(("\n".join(mtl) + "\n").encode("ascii"))


# --------------------------------------------------------------------------------------------
# (c) room.gltf + room.bin


def build_room() -> GltfBuilder:
    g = GltfBuilder()
    m_floor = g.material("floor_wood", (0.62, 0.46, 0.3, 1.0))
    m_wall = g.material("plaster", (0.86, 0.85, 0.8, 1.0), roughness=0.95)
    m_wood = g.material("furniture_wood", (0.45, 0.29, 0.17, 1.0), roughness=0.7)
    m_lamp = g.material("lamp_brass", (0.85, 0.7, 0.35, 1.0), metallic=1.0, roughness=0.35)
    m_crate = g.material("crate_pine", (0.7, 0.55, 0.32, 1.0))
    m_balloon = g.material("balloon_red", (0.85, 0.08, 0.1, 1.0), roughness=0.3)
    m_sat = g.material("satellite_foil", (0.8, 0.75, 0.45, 1.0), metallic=1.0, roughness=0.3)

    def closed_mesh(name: str, part: tuple[np.ndarray, np.ndarray], material: int) -> int:
        _check_closed(name, *part)
        return g.mesh(name, *part, material)

    # the room is 6 m (x) by 5 m (z) by 3 m (y) in its own frame, floor top at y = 0;
    # the room node moves and turns it so that world and local coordinates differ
    room = g.node("room", translation=(1.0, 0.0, -0.5),
                  rotation=quat_axis_angle((0, 1, 0), math.radians(10.0)))
    g.node("floor", closed_mesh("floor", box((6.0, 0.1, 5.0), (0.0, -0.05, 0.0)), m_floor),
           parent=room)
    g.node("wall_back", closed_mesh("wall_back", box((6.0, 3.0, 0.1)), m_wall), parent=room,
           translation=(0.0, 1.5, -2.55))
    g.node("wall_left", closed_mesh("wall_left", box((0.1, 3.0, 5.0)), m_wall), parent=room,
           translation=(-3.05, 1.5, 0.0))

    furniture = g.node("furniture", parent=room, translation=(0.4, 0.0, 0.2),
                       rotation=quat_axis_angle((0, 1, 0), math.radians(25.0)))
    legs = [box((0.06, 0.72, 0.06), (sx * 0.62, 0.36, sz * 0.32))
            for sx in (-1, 1) for sz in (-1, 1)]
    table_mesh = merge(box((1.4, 0.05, 0.8), (0.0, 0.745, 0.0)), *legs)
    table = g.node("table", closed_mesh("table", table_mesh, m_wood), parent=furniture)
    lamp_mesh = merge(
        tapered_cylinder(0.09, 0.07, 0.03, 16),
        tapered_cylinder(0.012, 0.012, 0.4, 10, base=(0.0, 0.03, 0.0)),
        tapered_cylinder(0.16, 0.08, 0.18, 16, base=(0.0, 0.34, 0.0)),
    )
    g.node("lamp", closed_mesh("lamp", lamp_mesh, m_lamp), parent=table,
           translation=(0.4, 0.77, -0.12))
    chair_legs = [box((0.04, 0.45, 0.04), (sx * 0.2, 0.225, sz * 0.2))
                  for sx in (-1, 1) for sz in (-1, 1)]
    chair_mesh = merge(box((0.46, 0.04, 0.46), (0.0, 0.47, 0.0)),
                       box((0.46, 0.5, 0.04), (0.0, 0.74, -0.21)), *chair_legs)
    g.node("chair", closed_mesh("chair", chair_mesh, m_wood), parent=furniture,
           translation=(0.1, 0.0, 0.75), rotation=quat_axis_angle((0, 1, 0), math.radians(170.0)))

    # crates share one unit-cube mesh (instancing) under a parent that scales by 0.5
    crate_mesh = closed_mesh("crate", box((1.0, 1.0, 1.0)), m_crate)
    crates = g.node("crates", parent=room, translation=(-2.2, 0.0, -1.7), scale=(0.5, 0.5, 0.5))
    g.node("crate_0", crate_mesh, parent=crates, translation=(0.0, 0.5, 0.0))
    g.node("crate_1", crate_mesh, parent=crates, translation=(1.25, 0.5, 0.2),
           rotation=quat_axis_angle((0, 1, 0), math.radians(30.0)))
    g.node("crate_2", crate_mesh, parent=crates, translation=(0.1, 1.5, 0.05),
           rotation=quat_axis_angle((0, 1, 0), math.radians(55.0)))
    g.node("crate_3", crate_mesh, parent=crates, translation=(0.3, 0.3, 1.6),
           rotation=quat_axis_angle((0, 1, 0), math.radians(-15.0)), scale=(1.6, 0.6, 1.0))

    # casters that shadow no receiver: a balloon high above and beside the room, and a model
    # satellite hung above and behind it (placed by a matrix, the other glTF way to give a
    # transform). Both stay within a few metres, so that the scene's box is the room's.
    ball_v, ball_f = icosphere(2)
    g.node("balloon", closed_mesh("balloon", (ball_v * 0.6, ball_f), m_balloon),
           translation=(6.0, 5.8, -1.5))
    sat_mesh = merge(box((1.0, 1.0, 1.6)), box((4.0, 0.04, 1.0), (-2.6, 0.0, 0.0)),
                     box((4.0, 0.04, 1.0), (2.6, 0.0, 0.0)))
    rot = quat_matrix(quat_axis_angle((1.0, 2.0, 0.5), math.radians(35.0)))
    matrix = np.eye(4)
    matrix[:3, :3] = rot * 0.4
    matrix[:3, 3] = (-4.5, 6.0, -6.0)
    g.node("satellite", closed_mesh("satellite", sat_mesh, m_sat), matrix=matrix)
    return g


# --------------------------------------------------------------------------------------------

OUTPUTS = ("tree.glb", "creature.obj", "creature.mtl", "room.gltf", "room.bin")


def generate(out_dir: str | Path = HERE) -> list[Path]:
    """Write every sample scene into ``out_dir`` (created if missing); returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    build_tree().write_glb(out / "tree.glb", extras={
        "note": "leaves are alpha 0.5 BLEND cards in four height bands; light from above",
        "suggested_light_direction": [-0.4, -1.0, -0.3],
    })
    write_creature(out)
    build_room().write_gltf(out / "room.gltf", extras={
        "note": "balloon and satellite cast onto no receiver (for shadow-volume culling)",
        "suggested_light_direction": [0.3, -1.0, -0.2],
    })
    return [out / name for name in OUTPUTS]


if __name__ == "__main__":
    generate(sys.argv[1] if len(sys.argv) > 1 else HERE)
