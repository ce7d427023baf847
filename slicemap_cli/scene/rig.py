"""Animated glTF scenes: the rest geometry once, and a pose (matrices, weights) per time.

``load_rig(path)`` reads a glTF 2.0 file's triangles in their local (mesh) coordinates, with
everything a pose needs (glTF 2.0 spec 3.7.3 skins, 3.7.2.2 morph targets, 3.11 animations):

- every vertex is a weighted sum over up to 8 entries of one matrix table (``Pose.matrices``,
  local -> world): a vertex of a rigid mesh has one entry, its node's world matrix; a vertex of
  a skinned mesh has its ``JOINTS_0/1`` and ``WEIGHTS_0/1`` (normalised to sum 1), whose
  matrices are ``world(joint) @ inverseBindMatrix`` (the skinned node's own transform is
  ignored, as the spec says);
- a primitive whose node's world matrix mirrors (negative determinant, glTF 2.0 spec 3.7.4)
  has its triangles' winding reversed in that pose, as the static loader does: per frame, since
  a scale channel can take the determinant's sign across zero (``Rig.faces_at``);
- before that, its morph target POSITION deltas are added, weighted by the mesh's default
  ``weights``, overridden by the node's ``weights``, overridden by an animation's weights channel.

``Rig.pose(t)`` evaluates one animation at ``t`` seconds (node TRS: ``local = T R S``, world =
parent world @ local, quaternions normalised) into a ``Pose``: that is all that changes per
frame. ``posing.pose_vertices`` (numba) applies a pose to the vertices; ``Rig.scene_at(pose)``
gives the posed ``Scene``. The static loader (``load_scene``) is not involved and unchanged.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import SceneError
from .animation import Animation, denormalise, read_animations
from .messages import fail, short_error
from .model import SceneObject

MAX_INFLUENCES = 8  # JOINTS_0/WEIGHTS_0 and JOINTS_1/WEIGHTS_1
_TRIANGLES, _STRIP, _FAN = 4, 5, 6


@dataclass
class Pose:
    """What changes per frame: the matrix table (M, 4, 4) and the morph weights (K,), float64,
    plus every node's world matrix (N, 4, 4) (lights and cameras on animated nodes)."""

    time: float
    matrices: np.ndarray
    weights: np.ndarray
    node_world: np.ndarray


@dataclass
class Rig:
    """Rest geometry and rigging of an animated scene (see the module doc).

    ``joints`` (V, 8) int32 rows of the matrix table, ``influence`` (V, 8) float64 weights
    (each row sums to 1), ``morph`` (V, 3) int32 (first delta row, first weight, target count),
    ``deltas`` (R, 3) float64, vertex-major per primitive: vertex v's target k is row
    ``morph[v, 0] + k``.
    """

    rest: np.ndarray
    faces: np.ndarray
    face_object: np.ndarray
    objects: list[SceneObject]
    joints: np.ndarray
    influence: np.ndarray
    morph: np.ndarray
    deltas: np.ndarray
    animations: list[Animation]
    slots: list[tuple[int, np.ndarray | None]]  # matrix table row: (node, inverse bind matrix or None)
    weight_slots: list[tuple[int, np.ndarray]]  # per morphed node: (node, its default weights (K,))
    header: dict = field(repr=False, default_factory=dict)
    roots: list[int] = field(default_factory=list)
    source: str = ""
    sha256: str = ""
    warnings: list[str] = field(default_factory=list)
    skins: int = 0
    object_nodes: list[int] = field(default_factory=list)  # per object: the node whose determinant sets its winding

    @property
    def morph_target_count(self) -> int:
        return int(sum(len(w) for _, w in self.weight_slots))

    def animation(self, choice: str | int | None) -> int:
        """The index of the animation named or numbered ``choice`` (None: the first)."""
        if not self.animations:
            raise SceneError(f"{self.source}: has no animations")
        if choice is None:
            return 0
        if isinstance(choice, int) or (isinstance(choice, str) and choice.isdigit()):
            index = int(choice)
            if 0 <= index < len(self.animations):
                return index
        for i, anim in enumerate(self.animations):
            if anim.name == choice:
                return i
        names = ", ".join(f"{i}: {a.name}" for i, a in enumerate(self.animations))
        raise SceneError(f"{self.source}: no animation {choice!r} (has {names})")

    def pose(self, t: float, animation: int | None = 0) -> Pose:
        """The pose at ``t`` seconds of animation ``animation`` (None: the rest pose)."""
        nodes = self.header.get("nodes", [])
        values = self.animations[animation].node_values(t) if animation is not None else {}
        world = np.tile(np.eye(4), (len(nodes), 1, 1))
        stack = [(root, np.eye(4)) for root in reversed(self.roots)]
        seen = set()
        while stack:
            node, parent = stack.pop()
            if node in seen:
                continue
            seen.add(node)
            world[node] = parent @ local_matrix(nodes[node], values.get(node, {}))
            stack.extend((c, world[node]) for c in reversed(nodes[node].get("children", [])))
        matrices = np.empty((len(self.slots), 4, 4))
        for row, (node, inverse_bind) in enumerate(self.slots):
            matrices[row] = world[node] if inverse_bind is None else world[node] @ inverse_bind
        weights = [values.get(node, {}).get("weights", default) for node, default in self.weight_slots]
        flat = np.concatenate(weights) if weights else np.zeros(0)
        return Pose(float(t), matrices, np.asarray(flat, dtype=np.float64), world)

    def mirrored(self, pose: Pose) -> np.ndarray:
        """(objects,) bool: is the object's node world matrix a mirror (determinant < 0) in ``pose``?"""
        if not self.object_nodes:
            return np.zeros(len(self.objects), dtype=bool)
        linear = pose.node_world[np.asarray(self.object_nodes, dtype=np.int64), :3, :3]
        return np.linalg.det(linear) < 0

    def faces_at(self, pose: Pose) -> np.ndarray:
        """(F, 3) int64 faces in ``pose``: ``faces`` with each mirrored object's winding reversed."""
        flips = self.mirrored(pose)
        if not flips.any():
            return self.faces
        faces = self.faces.copy()
        for obj in np.flatnonzero(flips):
            o = self.objects[obj]
            rows = slice(o.first_face, o.first_face + o.face_count)
            faces[rows] = faces[rows][:, [0, 2, 1]]
        return faces

    def posed_vertices(self, pose: Pose) -> np.ndarray:
        """(V, 3) float64 world positions of every vertex in ``pose`` (numba)."""
        from .posing import pose_vertices

        return pose_vertices(self, pose.matrices, pose.weights)

    def scene_at(self, pose: Pose):
        """The posed ``Scene`` (world-space triangles, the rig's objects)."""
        from .model import Scene

        vertices = self.posed_vertices(pose)
        bad = int(np.count_nonzero(~np.isfinite(vertices).all(axis=1)))
        if bad:
            raise SceneError(f"{self.source}: {bad} posed vertices are not finite at t={pose.time:g} s")
        return Scene(vertices, self.faces_at(pose), self.face_object, self.objects, self.source, self.sha256,
                     list(self.warnings))


def local_matrix(node: dict, animated: dict[str, np.ndarray]) -> np.ndarray:
    """A node's parent -> node matrix: its ``matrix`` (column-major), else T @ R @ S from its
    TRS with animated values taking the place of the node's own."""
    if "matrix" in node:
        return np.array(node["matrix"], dtype=np.float64).reshape(4, 4).T
    t = animated.get("translation", node.get("translation", (0.0, 0.0, 0.0)))
    r = animated.get("rotation", node.get("rotation", (0.0, 0.0, 0.0, 1.0)))
    s = animated.get("scale", node.get("scale", (1.0, 1.0, 1.0)))
    m = np.eye(4)
    m[:3, :3] = quaternion_matrix(np.asarray(r, dtype=np.float64)) * np.asarray(s, dtype=np.float64)[None, :]
    m[:3, 3] = t
    return m


def quaternion_matrix(q: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of quaternion [x, y, z, w], normalised first."""
    norm = float(np.sqrt(np.dot(q, q)))
    x, y, z, w = q / norm if norm > 0 else (0.0, 0.0, 0.0, 1.0)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def has_animation_data(path: str | Path) -> bool:
    """Does a glTF file (already readable as a scene) declare animations, skins or morph targets?"""
    from .glb import parse_glb, parse_json

    path = Path(path)
    try:
        data = path.read_bytes()
        header = parse_glb(path, data)[0] if path.suffix.lower() == ".glb" else parse_json(path, data)
    except Exception:
        return False
    meshes = header.get("meshes", [])
    targets = isinstance(meshes, list) and any(
        isinstance(m, dict) and any(isinstance(p, dict) and p.get("targets") for p in m.get("primitives", []) or [])
        for m in meshes)
    return bool(header.get("animations") or header.get("skins") or targets)


def load_rig(path: str | Path, *, allow_external_uris: bool = False) -> Rig:
    """Read an animated (or static) glTF file into a ``Rig``; SceneError (one line) on bad input."""
    import hashlib

    from .gltf import gltf_document
    from .source import read_source

    path = Path(path)
    data = read_source(path)
    if path.suffix.lower() not in (".gltf", ".glb"):
        raise fail(path, "animation needs a glTF scene (.gltf or .glb)")
    header, accessor, warnings = gltf_document(path, data, allow_external_uris)
    try:
        rig = _build(path, header, accessor, warnings)
    except SceneError as exc:
        text = str(exc)
        raise fail(path, text[len(str(path)) + 2:] if text.startswith(f"{path}: ") else text) from None
    except Exception as exc:  # a field of the wrong type
        raise fail(path, f"malformed glTF animation data ({short_error(exc)})") from None
    rig.source, rig.sha256 = str(path), hashlib.sha256(data).hexdigest()
    return rig


def _roots(header: dict) -> list[int]:
    nodes = header.get("nodes", [])
    scenes = header.get("scenes")
    if isinstance(scenes, list) and scenes:
        return list(scenes[header.get("scene", 0)].get("nodes", []))
    children = {c for n in nodes for c in n.get("children", [])}
    return [i for i in range(len(nodes)) if i not in children]


def _reached(header: dict, roots: list[int]) -> list[int]:
    nodes, order, stack, seen = header.get("nodes", []), [], list(reversed(roots)), set()
    while stack:
        n = stack.pop()
        if n in seen:
            raise SceneError(f"node {n} is reached twice (a cycle or a second parent)")
        seen.add(n)
        order.append(n)
        stack.extend(reversed(nodes[n].get("children", [])))
    return sorted(order)


def _morph_count(header: dict, m: int) -> int:
    mesh = header["meshes"][m]
    counts = {len(p.get("targets", [])) for p in mesh["primitives"]}
    if len(counts) > 1:
        raise SceneError(f"mesh {m}: its primitives have different morph target counts ({sorted(counts)})")
    k = counts.pop() if counts else 0
    if "weights" in mesh and len(mesh["weights"]) != k:
        raise SceneError(f"mesh {m}: morph target count mismatch ({len(mesh['weights'])} weights, {k} targets)")
    return k


def _build(path: Path, header: dict, accessor, warnings: list[str]) -> Rig:
    from .gltf import _gltf_material
    from .load import _unique_names

    nodes = header.get("nodes", [])
    roots = _roots(header)
    placed = _reached(header, roots)
    morph_counts = {}
    for n in placed:
        if "mesh" in nodes[n]:
            k = _morph_count(header, nodes[n]["mesh"])
            if k and "weights" in nodes[n] and len(nodes[n]["weights"]) != k:
                raise SceneError(f"node {n}: morph target count mismatch ({len(nodes[n]['weights'])} weights, {k} targets)")
            if k:
                morph_counts[n] = k
    animations = read_animations(header, accessor, morph_counts)
    slots: list[tuple[int, np.ndarray | None]] = []
    skin_base: dict[int, int] = {}
    weight_slots, weight_base = [], {}
    parts, names, materials, part_nodes, skipped = [], [], [], [], 0
    for n in placed:
        node = nodes[n]
        if "mesh" not in node:
            continue
        m = node["mesh"]
        mesh = header["meshes"][m]
        skin = node.get("skin")
        if skin is not None and skin not in skin_base:
            skin_base[skin] = len(slots)
            slots.extend(_skin_slots(header, skin, accessor))
        rigid_slot = None
        if skin is None:
            rigid_slot = len(slots)
            slots.append((n, None))
        if n in morph_counts:
            weight_base[n] = sum(len(w) for _, w in weight_slots)
            default = node.get("weights", mesh.get("weights", [0.0] * morph_counts[n]))
            weight_slots.append((n, np.asarray(default, dtype=np.float64)))
        for p, prim in enumerate(mesh["primitives"]):
            mode = prim.get("mode", _TRIANGLES)
            if mode not in (_TRIANGLES, _STRIP, _FAN):
                skipped += 1
                continue
            part = _primitive(header, accessor, n, m, p, prim, skin, skin_base.get(skin), rigid_slot,
                              weight_base.get(n), morph_counts.get(n, 0))
            if len(part[1]) == 0:
                continue
            parts.append(part)
            part_nodes.append(n)
            name = node.get("name") or mesh.get("name") or f"node{n}"
            names.append(name)
            materials.append(_gltf_material(header, m, p))
    if skipped:
        warnings.append(f"skipped {skipped} primitives that are not triangles, strips or fans (points, lines)")
    if not parts:
        raise SceneError("no triangles")
    return _join(parts, _unique_names(names), materials, animations, slots, weight_slots, header, roots,
                 warnings, len(skin_base), part_nodes)


def _skin_slots(header: dict, s: int, accessor) -> list[tuple[int, np.ndarray]]:
    skins = header.get("skins", [])
    if not (isinstance(s, int) and 0 <= s < len(skins)):
        raise SceneError(f"skin {s!r} does not exist (the file has {len(skins)})")
    skin = skins[s]
    joints = skin.get("joints", [])
    n_nodes = len(header.get("nodes", []))
    if not joints or not all(isinstance(j, int) and 0 <= j < n_nodes for j in joints):
        raise SceneError(f"skin {s}: joints must be node indices (the file has {n_nodes} nodes)")
    if "inverseBindMatrices" in skin:
        ibm, _ = accessor(skin["inverseBindMatrices"])
        ibm = np.asarray(ibm, dtype=np.float64).reshape(-1, 4, 4).transpose(0, 2, 1)  # column-major
        if len(ibm) < len(joints):
            raise SceneError(f"skin {s}: {len(ibm)} inverseBindMatrices for {len(joints)} joints")
    else:
        ibm = np.tile(np.eye(4), (len(joints), 1, 1))
    return [(j, ibm[k]) for k, j in enumerate(joints)]


def _primitive(header, accessor, n, m, p, prim, skin, base, rigid_slot, weight_first, k):
    """(rest (V, 3), faces (F, 3), joints (V, 8), influence (V, 8), morph (V, 3), deltas (V*k, 3))."""
    from .gltf_direct import fan_faces, strip_faces

    where = f"node {n} mesh {m} primitive {p}"
    attributes = prim["attributes"]
    rest, component = accessor(attributes["POSITION"])
    rest = denormalise(rest, component).reshape(-1, 3)
    v = len(rest)
    flat = np.asarray(accessor(prim["indices"])[0], dtype=np.int64).reshape(-1) if "indices" in prim else np.arange(v)
    if prim.get("mode", _TRIANGLES) == _FAN:
        faces = fan_faces(flat)
    elif prim.get("mode") == _STRIP:
        faces = strip_faces(flat)
    else:
        faces = flat[: len(flat) // 3 * 3].reshape(-1, 3)
    if len(faces) and (faces.min() < 0 or faces.max() >= v):
        raise SceneError(f"{where}: vertex indices out of range (0..{v - 1})")
    joints = np.zeros((v, MAX_INFLUENCES), dtype=np.int32)
    influence = np.zeros((v, MAX_INFLUENCES), dtype=np.float64)
    if skin is None:
        joints[:, 0], influence[:, 0] = rigid_slot, 1.0
    else:
        joints, influence = _skin_influence(header, accessor, attributes, skin, base, v, where)
    morph = np.zeros((v, 3), dtype=np.int32)
    deltas = np.zeros((v * k, 3))
    if k:
        targets = prim.get("targets", [])
        block = np.zeros((v, k, 3))
        for t, target in enumerate(targets):
            if "POSITION" in target:
                d, component = accessor(target["POSITION"])
                d = denormalise(d, component).reshape(-1, 3)
                if len(d) != v:
                    raise SceneError(f"{where}: morph target {t} has {len(d)} positions for {v} vertices")
                block[:, t] = d
        deltas = block.reshape(-1, 3)
        morph[:, 0] = np.arange(v) * k  # made global in _join
        morph[:, 1], morph[:, 2] = weight_first, k
    return rest, faces, joints, influence, morph, deltas


def _skin_influence(header, accessor, attributes, skin, base, v, where):
    count = len(header["skins"][skin]["joints"])
    joints, weights = [], []
    for set_ in (0, 1):
        if f"JOINTS_{set_}" not in attributes:
            continue
        j, _ = accessor(attributes[f"JOINTS_{set_}"])
        w, component = accessor(attributes.get(f"WEIGHTS_{set_}", -1)) if f"WEIGHTS_{set_}" in attributes else (None, 0)
        if w is None:
            raise SceneError(f"{where}: JOINTS_{set_} without WEIGHTS_{set_}")
        j, w = np.asarray(j, dtype=np.int64).reshape(-1, 4), denormalise(w, component).reshape(-1, 4)
        if len(j) != v or len(w) != v:
            raise SceneError(f"{where}: JOINTS_{set_}/WEIGHTS_{set_} have {len(j)}/{len(w)} rows for {v} vertices")
        joints.append(j)
        weights.append(w)
    if not joints:
        raise SceneError(f"{where}: the node has a skin but the primitive has no JOINTS_0/WEIGHTS_0")
    j, w = np.concatenate(joints, axis=1), np.concatenate(weights, axis=1)
    if not np.isfinite(w).all():
        bad = int(np.argmax(~np.isfinite(w).all(axis=1)))
        raise SceneError(f"{where}: vertex {bad} has a NaN or infinite joint weight")
    w = np.where(w > 0, w, 0.0)
    used = w > 0
    if (j[used] >= count).any() or (j[used] < 0).any():
        bad = int(j[used].max())
        raise SceneError(f"{where}: joint index {bad} is past the skin's {count} joints")
    total = w.sum(axis=1)
    if (total <= 0).any():
        bad = int(np.argmax(total <= 0))
        raise SceneError(f"{where}: vertex {bad}'s joint weights sum to 0")
    w = w / total[:, None]
    out_j = np.zeros((v, MAX_INFLUENCES), dtype=np.int32)
    out_w = np.zeros((v, MAX_INFLUENCES))
    out_j[:, : j.shape[1]] = np.where(used, j, 0) + base
    out_w[:, : w.shape[1]] = w
    return out_j, out_w


def _join(parts, names, materials, animations, slots, weight_slots, header, roots, warnings, skins, part_nodes) -> Rig:
    offsets = np.cumsum([0] + [len(part[0]) for part in parts])
    delta_offsets = np.cumsum([0] + [len(part[5]) for part in parts])
    morph = []
    for i, part in enumerate(parts):
        rows = part[4].copy()
        rows[:, 0] += delta_offsets[i]
        morph.append(rows)
    objects, first = [], 0
    for i, (part, name, (color, opacity, mode)) in enumerate(zip(parts, names, materials)):
        objects.append(SceneObject(i, name, first, len(part[1]), tuple(color), float(opacity), mode, False))
        first += len(part[1])
    faces = np.concatenate([part[1] + offsets[i] for i, part in enumerate(parts)]).astype(np.int64)
    counts = [len(part[1]) for part in parts]
    return Rig(
        rest=np.ascontiguousarray(np.concatenate([p[0] for p in parts]), dtype=np.float64),
        faces=faces,
        face_object=np.repeat(np.arange(len(parts), dtype=np.int32), counts),
        objects=objects,
        joints=np.ascontiguousarray(np.concatenate([p[2] for p in parts]), dtype=np.int32),
        influence=np.ascontiguousarray(np.concatenate([p[3] for p in parts])),
        morph=np.ascontiguousarray(np.concatenate(morph), dtype=np.int32),
        deltas=np.ascontiguousarray(np.concatenate([p[5] for p in parts]).reshape(-1, 3)),
        animations=animations, slots=slots, weight_slots=weight_slots, header=header, roots=roots,
        warnings=warnings, skins=skins, object_nodes=list(part_nodes),
    )
