"""glTF 2.0 triangles read straight from the JSON and the buffers, without trimesh.

``import trimesh`` costs about 0.75 s (scipy, networkx), many times the work of loading a small
model, so the common glTF goes around it: ``direct_placements`` walks the scene graph, builds
each node's matrix and decodes the POSITION and indices accessors itself, and returns what the
trimesh path in ``gltf`` would have made of the file, bitwise: the same instances in the same
order, the same float64 vertices and int64 faces, the same world matrices. TRIANGLE_FAN
primitives, which trimesh skips, are fanned here (``fan_faces``) and on the trimesh path alike.

Bitwise, because this repeats trimesh's own arithmetic (trimesh 4.x/5.x, ``exchange/gltf`` and
``scene/transforms``), not just the glTF spec:

- a node's matrix is ``matrix.T`` (or the identity), then ``np.dot`` with the translation, the
  rotation (``quaternion_matrix``, [x, y, z, w] reordered to [w, x, y, z]) and the scale, in that
  order, each the same numpy expression trimesh evaluates;
- a mesh node's world matrix is its own edge when its parent is the scene root, else the chain
  from the root with every link within 1e-8 of the identity dropped, then ``np.linalg.multi_dot``;
  a node with several triangle primitives hangs one identity-matrix frame per primitive under
  its own, which puts even a root node's matrix through that chain; and then ``fix_rigid``
  (an SVD that squares up almost-rigid rotations) as trimesh's scene graph applies it;
- the scene is ``scene`` (else 0) of ``scenes``; without ``scenes`` nothing is placed; nodes are
  visited in trimesh's order (a stack), which decides which camera nodes trimesh takes out of
  the scene, mesh and all: every one it visits until one has a complete perspective camera.

Anything it does not handle exactly, or where trimesh would raise or behave oddly, makes it
return None, and the caller goes through trimesh as before: primitive modes trimesh converts
(points, lines, strips), primitive or bufferView extensions (Draco, meshopt), the compression and
instancing extensions, COLOR_0 and custom ``_`` attributes, empty accessors, index counts that are
not a multiple of 3, nodes reached twice, nodes hung below a node trimesh leaves out, names that
are not strings, malformed transforms, a camera whose name could collide with a frame name, a
JSON with a byte-order mark (trimesh's parser refuses it), and any exception at all. A fallback
costs only time: it never changes a result. Side files are read through the paths the checks in
``gltf`` allowed (``allowed``) and nothing else; data: URIs are decoded as trimesh decodes them.
"""
from __future__ import annotations

import base64
import os
from collections import deque
from typing import NamedTuple

import numpy as np

#: glTF componentType -> numpy dtype, and accessor type -> numpy shape of one element (trimesh's).
_DTYPES = {5120: "<i1", 5121: "<u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
_SHAPES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": (2, 2), "MAT3": (3, 3), "MAT4": (4, 4)}
_TRIANGLES = 4
#: TRIANGLE_FAN: trimesh skips fans; both readers here fan them into triangles (``fan_faces``),
#: the trimesh path by handing trimesh the fanned indices as a TRIANGLES primitive.
_FAN = 6
#: Modes trimesh turns into points, lines or (strips) triangles of its own: left to trimesh.
_CONVERTED_MODES = {0, 1, 5}
_INDEX_TYPES = {5121, 5123, 5125}
#: Extensions that change geometry (decoded by trimesh, refused, or placing copies).
_GEOMETRY_EXTENSIONS = {
    "KHR_draco_mesh_compression", "EXT_meshopt_compression", "KHR_meshopt_compression",
    "EXT_mesh_gpu_instancing",
}
#: Link matrices within this of the identity are dropped from a chain (trimesh's SceneGraph.get).
_IDENTITY_TOLERANCE = 1e-8
#: fix_rigid repairs rotations off by more than float zero and less than this.
_RIGID_DEVIANCE = 1e-5
_EPS = np.finfo(float).eps * 4.0
_IDENTITY = np.eye(4)
_IDENTITY.flags["WRITEABLE"] = False
_WORLD = "world"


class Placement(NamedTuple):
    """One triangle primitive of one node, as the trimesh path would place it."""

    node: int
    mesh: int
    primitive: int
    transform: np.ndarray  # (4, 4) float64, local -> world
    vertices: np.ndarray  # (V, 3) float64, the accessor's values (normalized ones not yet scaled)
    faces: np.ndarray  # (F, 3) int64


class _Fallback(Exception):
    """The file needs the trimesh path."""


def direct_placements(
    header: dict, binary: bytes | None, allowed: dict[str, list[str]], utf8_bom: bool
) -> list[Placement] | None:
    """The placements sorted by node then primitive, or None where trimesh must read the file.

    ``header`` and ``binary`` are the parsed JSON and the .glb's BIN chunk, already through the
    checks in ``gltf`` (``_check_gltf``), ``allowed`` the buffer files those checks passed.
    ``utf8_bom``: the JSON starts with a UTF-8 byte-order mark.
    """
    if utf8_bom:
        return None
    try:
        return _placements(header, binary, allowed)
    except Exception:  # _Fallback, or anything unforeseen: trimesh decides (and words any error)
        return None


def _placements(header: dict, binary: bytes | None, allowed: dict[str, list[str]]) -> list[Placement]:
    _require_supported(header)
    nodes = header.get("nodes", [])
    triangles = _triangle_primitives(header)
    graph = _scene_graph(header, nodes, triangles)
    views = _buffer_views(header, binary, allowed)
    arrays: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
    out = []
    for node in sorted(graph):
        parent, matrix = graph[node]
        mesh = nodes[node].get("mesh")
        prims = triangles[mesh] if mesh is not None else []
        if not prims:
            continue
        chain = _chain(graph, node)
        if len(prims) > 1:  # one identity frame per primitive under the node's frame
            transform = _fix_rigid(_multiply(chain + [np.array(_IDENTITY, dtype=np.float64)]))
        elif parent is None:  # the root -> node edge itself
            transform = _fix_rigid(matrix)
        else:
            transform = _fix_rigid(_multiply(chain))
        for p in prims:
            if (mesh, p) not in arrays:
                arrays[(mesh, p)] = _primitive_arrays(header, views, header["meshes"][mesh]["primitives"][p])
            vertices, faces = arrays[(mesh, p)]
            out.append(Placement(node, mesh, p, transform, vertices, faces))
    return out


def _require_supported(header: dict) -> None:
    """What the file as a whole must be for this reader, and for trimesh to read it without error."""
    asset = header.get("asset", {})
    if not isinstance(asset, dict):
        raise _Fallback
    version = asset.get("version", "2.0")  # trimesh's parse of it must succeed and say >= 2
    major = int(version.split(".", 1)[0]) if isinstance(version, str) else int(float(version))
    if major < 2:
        raise _Fallback
    used, required = header.get("extensionsUsed", []), header.get("extensionsRequired", [])
    if not isinstance(used, list) or not isinstance(required, list):
        raise _Fallback
    if _GEOMETRY_EXTENSIONS.intersection(used) or _GEOMETRY_EXTENSIONS.intersection(required):
        raise _Fallback
    if "bufferViews" not in header or "accessors" not in header:
        raise _Fallback
    if any(view.get("extensions") for view in header["bufferViews"]):
        raise _Fallback
    for acc in header["accessors"]:
        # trimesh's strided read of an empty accessor can trip its own assertion: not worth it
        if acc["count"] == 0 and "bufferView" in acc:
            raise _Fallback
    for node in header.get("nodes", []):
        if "name" in node and not isinstance(node["name"], str):
            raise _Fallback


def fan_faces(indices: np.ndarray) -> np.ndarray:
    """(n - 2, 3) int64 triangles of a TRIANGLE_FAN over ``indices`` (n,): triangle i is
    (v[i + 1], v[i + 2], v[0]), glTF 2.0 spec 3.7.2.1 (the same winding as (v0, v[i+1], v[i+2]))."""
    flat = np.asarray(indices, dtype=np.int64).reshape(-1)
    if len(flat) < 3:
        return np.zeros((0, 3), dtype=np.int64)
    return np.stack([flat[1:-1], flat[2:], np.full(len(flat) - 2, flat[0])], axis=1)


def strip_faces(indices: np.ndarray) -> np.ndarray:
    """(n - 2, 3) int64 triangles of a TRIANGLE_STRIP over ``indices`` (n,), glTF 2.0 spec
    3.7.2.1: triangle i is (v[i], v[i+1], v[i+2]) for even i and (v[i+2], v[i+1], v[i]) for odd
    i (the spec's orientation; the vertex order trimesh gives the static reader's strips)."""
    flat = np.asarray(indices, dtype=np.int64).reshape(-1)
    if len(flat) < 3:
        return np.zeros((0, 3), dtype=np.int64)
    tri = np.stack([flat[:-2], flat[1:-1], flat[2:]], axis=1)
    tri[1::2] = tri[1::2, ::-1]
    return tri


def fan_vertex_count(header: dict, prim: dict) -> int:
    """How many vertices a primitive's fan runs through (its indices, else its POSITIONs)."""
    accessor = prim["indices"] if "indices" in prim else prim["attributes"]["POSITION"]
    return int(header["accessors"][accessor]["count"])


def _is_index(value: object, length: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value < length


def _numbers(value: object, n: int) -> bool:
    return (
        isinstance(value, list) and len(value) == n
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
    )


def _triangle_primitives(header: dict) -> list[list[int]]:
    """Per mesh, the primitive indices trimesh makes a Trimesh of (all of them TRIANGLES here).

    Every primitive is looked at, used or not, since trimesh reads them all.
    """
    accessors = header["accessors"]
    out = []
    for mesh in header.get("meshes", []):
        if "name" in mesh and not isinstance(mesh["name"], str):
            raise _Fallback
        kept = []
        for p, prim in enumerate(mesh["primitives"]):
            mode = prim.get("mode", _TRIANGLES)
            if prim.get("extensions") or "attributes" not in prim or mode in _CONVERTED_MODES:
                raise _Fallback
            if mode == _FAN and fan_vertex_count(header, prim) < 3:
                continue  # no triangle
            if mode not in (_TRIANGLES, _FAN):
                continue  # loops, strips of lines, unknown modes: trimesh skips them
            attributes = prim["attributes"]
            if "COLOR_0" in attributes or any(k.startswith("_") for k in attributes):
                raise _Fallback
            if "NORMAL" in attributes and not _is_index(attributes["NORMAL"], len(accessors)):
                raise _Fallback
            count = accessors[attributes["POSITION"]]["count"]
            if count == 0:
                raise _Fallback
            per_triangle = 3 if mode == _TRIANGLES else 1  # a fan takes any count from 3
            if "indices" in prim:
                indices = accessors[prim["indices"]]
                if indices["componentType"] not in _INDEX_TYPES or indices["count"] % per_triangle:
                    raise _Fallback
            elif count % per_triangle:
                raise _Fallback
            kept.append(p)
        out.append(kept)
    return out


def _scene_graph(header: dict, nodes: list, triangles: list[list[int]]) -> dict[int, tuple[int | None, np.ndarray]]:
    """node -> (parent node or None for the root, edge matrix) for every node trimesh places.

    Visits the nodes in trimesh's order; leaves out the camera node trimesh takes out (and every
    mesh node whose mesh has no triangle primitive, as trimesh does).
    """
    if "scenes" in header:
        scenes, index = header["scenes"], header.get("scene", 0)
        if not isinstance(scenes, list) or not _is_index(index, len(scenes)) or not isinstance(scenes[index], dict):
            raise _Fallback
        roots = scenes[index].get("nodes", [])
        if not isinstance(roots, list) or not all(_is_index(r, len(nodes)) for r in roots):
            raise _Fallback
    else:
        roots = []  # trimesh places nothing
    queue = deque((None, root) for root in roots)
    consumed, graph, seen = set(), {}, set()
    camera_name: object = _Fallback  # none taken yet
    while queue:
        edge = queue.pop()
        if edge in consumed:
            continue
        consumed.add(edge)
        parent, b = edge
        if b in seen:  # a second parent or a cycle: trimesh's forest would re-hang the node
            raise _Fallback
        seen.add(b)
        child = nodes[b]
        children = child.get("children", [])
        if not isinstance(children, list):
            raise _Fallback
        if "children" in child:
            queue.extend((b, i) for i in children)
        matrix = _node_matrix(child)
        if "camera" in child and camera_name is _Fallback:
            # until trimesh has its camera, it leaves out every camera node it visits
            taken, name = _perspective_camera(header, child["camera"])
            if taken:
                camera_name = name
            if children:  # they would hang from a frame that is not in the graph
                raise _Fallback
            continue
        if "mesh" in child and not triangles[child["mesh"]]:
            if children:
                raise _Fallback
            continue
        graph[b] = (parent, np.array(matrix, dtype=np.float64))
    if camera_name is not _Fallback and _camera_may_collide(camera_name, nodes):
        raise _Fallback
    return graph


def _node_matrix(node: dict) -> np.ndarray:
    """The parent -> node matrix exactly as trimesh's glTF loader computes it."""
    if "matrix" in node:
        if not _numbers(node["matrix"], 16):
            raise _Fallback
        matrix = np.array(node["matrix"], dtype=np.float64).reshape((4, 4)).T
    else:
        matrix = _IDENTITY
    if "translation" in node:
        if not _numbers(node["translation"], 3):
            raise _Fallback
        matrix = np.dot(matrix, _translation_matrix(node["translation"]))
    if "rotation" in node:
        if not _numbers(node["rotation"], 4):
            raise _Fallback
        quat = np.reshape(node["rotation"], 4)[[3, 0, 1, 2]]
        matrix = np.dot(matrix, _quaternion_matrix(quat))
    if "scale" in node:
        if not _numbers(node["scale"], 3):
            raise _Fallback
        matrix = np.dot(matrix, np.diag(np.concatenate((node["scale"], [1.0]))))
    return matrix


def _translation_matrix(direction: list) -> np.ndarray:
    """trimesh.transformations.translation_matrix for a 3-vector."""
    m = np.eye(4)
    m[:3, 3] = direction[:3]
    return m


def _quaternion_matrix(quaternion: np.ndarray) -> np.ndarray:
    """trimesh.transformations.quaternion_matrix, [w, x, y, z], operation for operation."""
    q = np.array(quaternion, dtype=np.float64).reshape((-1, 4))
    n = np.dot(q * q, [1.0] * q.shape[1])  # trimesh.util.diagonal_dot(q, q)
    num_qs = len(n)
    identities = n < _EPS
    q[~identities, :] *= np.sqrt(2.0 / n[~identities, None])
    q = q[:, None, :] * q[:, :, None]
    ret = np.zeros((num_qs, 4, 4))
    ret[:, 0, 0] = 1.0 - q[:, 2, 2] - q[:, 3, 3]
    ret[:, 0, 1] = q[:, 1, 2] - q[:, 3, 0]
    ret[:, 0, 2] = q[:, 1, 3] + q[:, 2, 0]
    ret[:, 1, 0] = q[:, 1, 2] + q[:, 3, 0]
    ret[:, 1, 1] = 1.0 - q[:, 1, 1] - q[:, 3, 3]
    ret[:, 1, 2] = q[:, 2, 3] - q[:, 1, 0]
    ret[:, 2, 0] = q[:, 1, 3] - q[:, 2, 0]
    ret[:, 2, 1] = q[:, 2, 3] + q[:, 1, 0]
    ret[:, 2, 2] = 1.0 - q[:, 1, 1] - q[:, 2, 2]
    ret[:, 3, 3] = 1.0
    ret[identities] = np.eye(4)[None, ...]
    return ret.squeeze()


def _perspective_camera(header: dict, index: object) -> tuple[bool, object]:
    """(does trimesh make this node's camera the scene's camera, the camera's name).

    trimesh takes a perspective camera with znear, aspectRatio and yfov; after that it leaves
    camera nodes in the scene. Anything that would make trimesh raise falls back.
    """
    cameras = header.get("cameras")
    if not isinstance(cameras, list) or not _is_index(index, len(cameras)) or not isinstance(cameras[index], dict):
        raise _Fallback
    camera = cameras[index]
    if "perspective" not in camera:
        return False, None
    perspective = camera["perspective"]
    if not isinstance(perspective, dict):
        raise _Fallback
    fields = ("znear", "aspectRatio", "yfov")
    if not all(k in perspective for k in fields):
        return False, None  # trimesh catches the KeyError and keeps the node
    values = [perspective[k] for k in fields]
    if not _numbers(values, 3) or not np.all(np.isfinite(values)):
        raise _Fallback
    name = camera.get("name")
    if name is not None and not isinstance(name, str):
        raise _Fallback
    return True, name


def _name_base(name: str) -> str:
    return name.rsplit("_", 1)[0]


def _camera_may_collide(camera_name: str | None, nodes: list) -> bool:
    """Could trimesh's camera frame take the name of a frame in the graph (and re-hang it)?

    Every frame name trimesh makes starts with the part before the last '_' of a node's name
    (else its index), of 'world' or of 'geometry' (trimesh's unique_name only appends '_<n>'
    to those), so a camera name that starts with none of them is safe. A camera without a name
    is called 'camera_' + 6 random upper-case hex digits.
    """
    bases = {_name_base(node.get("name", str(i))) for i, node in enumerate(nodes)} | {_WORLD, "geometry"}
    if camera_name is None:
        return any(_may_start_random_camera_name(base) for base in bases)
    return any(camera_name.startswith(base) for base in bases)


def _may_start_random_camera_name(base: str) -> bool:
    if len(base) > 13:
        return False
    for k, ch in enumerate(base):
        if (k < 7 and ch != "camera_"[k]) or (k >= 7 and ch not in "0123456789ABCDEF"):
            return False
    return True


def _chain(graph: dict, node: int) -> list[np.ndarray]:
    """The edge matrices from the root down to ``node``."""
    chain = []
    while node is not None:
        parent, matrix = graph[node]
        chain.append(matrix)
        node = parent
    return chain[::-1]


def _multiply(matrices: list[np.ndarray]) -> np.ndarray:
    """trimesh's SceneGraph.get over a path: near-identity links dropped, then multi_dot."""
    matrices = [m for m in matrices if np.abs(m - _IDENTITY).max() > _IDENTITY_TOLERANCE]
    if len(matrices) == 0:
        return _IDENTITY
    if len(matrices) == 1:
        return matrices[0]
    return np.linalg.multi_dot(matrices)


def _fix_rigid(matrix: np.ndarray) -> np.ndarray:
    """trimesh.transformations.fix_rigid(matrix, 1e-5), which trimesh's scene graph applies."""
    dim = matrix.shape[0] - 1
    check = np.abs(np.dot(matrix[:dim, :dim], matrix[:dim, :dim].T) - _IDENTITY[:dim, :dim]).max()
    if check > 1e-13 and check < _RIGID_DEVIANCE:
        u, _, v = np.linalg.svd(matrix[:dim, :dim])
        repaired = np.eye(dim + 1)
        repaired[:dim, :dim] = np.dot(u, v)
        repaired[:dim, dim] = matrix[:dim, dim]
        if not np.allclose(repaired, matrix, atol=_RIGID_DEVIANCE):  # trimesh asserts this
            raise _Fallback
        return repaired
    return matrix


def _buffer_views(header: dict, binary: bytes | None, allowed: dict[str, list[str]]) -> list[memoryview]:
    """Every bufferView's bytes; every buffer is read, as trimesh reads them all."""
    buffers = []
    for buf in header.get("buffers", []):
        uri = buf.get("uri")
        if uri is None:  # the checks allow this for a .glb's buffer 0 only, with a BIN chunk
            buffers.append(binary)
        elif uri[:5].lower() == "data:":
            start = uri.find("base64,")  # trimesh's decoding of a data: URI
            if start < 0:
                raise _Fallback
            buffers.append(base64.b64decode(uri[start + 7 :]))
        else:
            if "base64," in uri:  # trimesh would decode the name as base64 rather than read it
                raise _Fallback
            found = [p for p in allowed[uri] if os.path.isfile(p)]
            if not found:
                raise _Fallback
            with open(found[0], "rb") as f:
                buffers.append(f.read())
    views = []
    for view in header["bufferViews"]:
        start = view.get("byteOffset", 0)
        data = memoryview(buffers[view["buffer"]])[start : start + view["byteLength"]]
        if len(data) != view["byteLength"]:
            raise _Fallback
        views.append(data)
    return views


def _accessor(header: dict, views: list[memoryview], index: int) -> np.ndarray:
    """An accessor's values as trimesh reads them (its dtype and shape, byteStride honoured)."""
    acc = header["accessors"][index]
    count = acc["count"]
    dtype = np.dtype(_DTYPES[acc["componentType"]])
    per_item = _SHAPES[acc["type"]]
    shape = np.append(count, per_item)
    per_count = np.abs(np.prod(per_item))
    if "bufferView" not in acc:
        return np.zeros(count * per_count, dtype=dtype).reshape(shape)
    view = header["bufferViews"][acc["bufferView"]]
    data = views[acc["bufferView"]]
    start = acc.get("byteOffset", 0)
    if "byteStride" in view:
        stride = view["byteStride"]
        per_row = per_count * dtype.itemsize
        length = (count - 1) * stride + per_row
        if not (stride > 0 and 0 <= start <= start + length <= len(data)):
            raise _Fallback
        rows = np.lib.stride_tricks.as_strided(
            np.frombuffer(data, dtype=np.uint8, offset=start, count=length), [count, per_row], [stride, 1]
        )
        return np.array(rows.view(dtype).reshape(shape))
    length = dtype.itemsize * count * per_count
    return np.frombuffer(data[start : start + length], dtype=dtype).reshape(shape)


def fan_indices(header: dict, binary: bytes | None, allowed: dict[str, list[str]], prim: dict) -> np.ndarray | None:
    """The TRIANGLES index list (3 per triangle) of a TRIANGLE_FAN primitive, read as this reader
    reads accessors; None where it cannot read them (the caller then skips the fan)."""
    try:
        flat = np.arange(fan_vertex_count(header, prim))
        if "indices" in prim:
            flat = _accessor(header, _buffer_views(header, binary, allowed), prim["indices"])
        return fan_faces(flat).reshape(-1)
    except Exception:
        return None


def _primitive_arrays(header: dict, views: list[memoryview], prim: dict) -> tuple[np.ndarray, np.ndarray]:
    """(float64 vertices, int64 faces) of a TRIANGLES primitive, as trimesh's Trimesh holds them
    (a TRIANGLE_FAN's faces are ``fan_faces`` of its indices)."""
    vertices = np.asarray(_accessor(header, views, prim["attributes"]["POSITION"]), order="C", dtype=np.float64)
    if prim.get("mode") == _FAN:
        flat = _accessor(header, views, prim["indices"]) if "indices" in prim else np.arange(len(vertices))
        return vertices, fan_faces(flat)
    if "indices" in prim:
        faces = _accessor(header, views, prim["indices"]).reshape((-1, 3))
    else:  # drawArrays: consecutive vertex triples
        faces = np.arange(len(vertices), dtype=np.int64).reshape((-1, 3))
    return vertices, np.asarray(faces, dtype=np.int64)


#: For ``gltf_attrs``: the same accessor reads for the TEXCOORD and COLOR_0 attributes.
buffer_views = _buffer_views
accessor_values = _accessor
