"""Scenes: world-space triangles with named objects and materials. No GL.

``load_scene(path)`` reads glTF 2.0 (.gltf, .glb), OBJ (+.mtl) and PLY through trimesh, applies
every node transform and returns a ``Scene``: plain numpy arrays plus one ``SceneObject`` per
named mesh instance.
"""
from __future__ import annotations

import base64
import binascii
import fnmatch
import hashlib
import importlib.util
import io
import json
import os
import re
import struct
import urllib.parse
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import trimesh

from .errors import SceneError


@dataclass
class SceneObject:
    """One named mesh instance of a scene.

    ``first_face`` and ``face_count`` select its rows in ``Scene.faces``. ``opacity`` is the
    alpha the effects use (glTF baseColorFactor alpha and alphaMode, OBJ ``d``/``Tr``);
    1.0 is opaque.
    """

    id: int
    name: str
    first_face: int
    face_count: int
    base_color: tuple[float, float, float, float] = (0.8, 0.8, 0.8, 1.0)
    opacity: float = 1.0
    alpha_mode: str = "OPAQUE"
    watertight: bool = False


@dataclass
class Scene:
    """Triangles in world space.

    Attributes
    ----------
    vertices : (V, 3) float64
        World positions, every node transform applied.
    faces : (F, 3) int64
        Vertex indices; the faces of each object are contiguous.
    face_object : (F,) int32
        ``SceneObject.id`` of each face.
    objects : list of SceneObject
    source : str
        The file it came from ('' for generated scenes).
    sha256 : str
        Hex digest of the file's bytes ('' for generated scenes).
    warnings : list of str
        What was skipped or repaired while loading (points, lines, degenerate faces).
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_object: np.ndarray
    objects: list[SceneObject]
    source: str = ""
    sha256: str = ""
    warnings: list[str] = field(default_factory=list)

    @classmethod
    def from_arrays(cls, vertices: np.ndarray, faces: np.ndarray, name: str = "mesh") -> "Scene":
        """A one-object scene from a vertex and a face array (for tests and the library)."""
        vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        obj = SceneObject(id=0, name=name, first_face=0, face_count=len(faces))
        return cls(vertices, faces, np.zeros(len(faces), np.int32), [obj])

    @property
    def triangle_count(self) -> int:
        return int(len(self.faces))

    def triangles(self) -> np.ndarray:
        """(F, 3, 3) float64 corner positions."""
        return self.vertices[self.faces]

    def bounds(self) -> np.ndarray:
        """(2, 3) float64 axis-aligned world bounds of the vertices the faces use."""
        used = self.used_vertices()
        return np.stack([used.min(axis=0), used.max(axis=0)])

    def used_vertices(self) -> np.ndarray:
        """(N, 3) float64: the vertices some face refers to (in vertex order)."""
        if len(self.faces) == 0:
            raise SceneError(f"{self.source or 'scene'}: no triangles")
        # A mask, not np.unique: no sort of the 3F indices (0.7 s on a 1M-triangle scene).
        used = np.zeros(len(self.vertices), dtype=bool)
        used[self.faces.ravel()] = True
        return self.vertices if used.all() else self.vertices[used]

    def object_names(self) -> list[str]:
        return [o.name for o in self.objects]

    def select(self, patterns: Sequence[str] | None) -> "Scene":
        """The sub-scene of objects whose name matches any glob in ``patterns`` (None: all)."""
        if not patterns:
            return self
        keep = [o for o in self.objects if any(fnmatch.fnmatchcase(o.name, p) for p in patterns)]
        if not keep:
            raise SceneError(
                f"{self.source or 'scene'}: no object matches {', '.join(patterns)} "
                f"(objects: {', '.join(self.object_names()[:20])})"
            )
        rows = np.concatenate([np.arange(o.first_face, o.first_face + o.face_count) for o in keep])
        objects, start = [], 0
        for o in keep:
            objects.append(SceneObject(o.id, o.name, start, o.face_count, o.base_color, o.opacity, o.alpha_mode, o.watertight))
            start += o.face_count
        return Scene(self.vertices, self.faces[rows], self.face_object[rows], objects, self.source, self.sha256, list(self.warnings))


# ---------------------------------------------------------------------------------------------
# Loading
# ---------------------------------------------------------------------------------------------

#: Extension -> human name; the formats ``load_scene`` reads.
SCENE_FORMATS = {".glb": "glTF binary", ".gltf": "glTF", ".obj": "OBJ", ".ply": "PLY"}

#: glTF componentType -> bytes, and accessor type -> components.
_COMPONENT_BYTES = {5120: 1, 5121: 1, 5122: 2, 5123: 2, 5125: 4, 5126: 4}
_TYPE_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
#: Primitive modes trimesh turns into geometry (points, lines, triangles, strips); the rest it drops.
_GLTF_MODES_READ = {0, 1, 4, 5}
_GLTF_MODE_NAMES = {2: "LINE_LOOP", 3: "LINE_STRIP", 6: "TRIANGLE_FAN"}
#: An accessor without a bufferView is allocated as zeros: refuse absurd ones before numpy tries.
_MAX_ZERO_ACCESSOR_BYTES = 1 << 30
_GLB_MAGIC, _GLB_JSON, _GLB_BIN = b"glTF", 0x4E4F534A, 0x004E4942
#: ``scheme:`` at the start of a URI reference (RFC 3986); also catches Windows drive letters.
_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.\-]*:")
#: trimesh rounds positions to this many decimals before merging (trimesh.tol.merge = 1e-8).
_MERGE_DIGITS = 8
#: glTF's default material (spec 3.9.2): white, opaque.
_GLTF_DEFAULT = ((1.0, 1.0, 1.0, 1.0), 1.0, "OPAQUE")


@dataclass
class _Instance:
    """One mesh placed in the world, before the arrays are joined."""

    name: str
    transform: np.ndarray  # (4, 4) local -> world
    vertices: np.ndarray  # (V, 3) local
    faces: np.ndarray  # (F, 3)
    material: tuple  # (base_color, opacity, alpha_mode)


def load_scene(
    path: str | Path,
    *,
    allow_external_uris: bool = False,
    compute_watertight: bool = True,
) -> Scene:
    """Read a scene file into world-space arrays.

    Parameters
    ----------
    path : str or Path
        A ``.glb``, ``.gltf``, ``.obj`` (its ``.mtl`` is read for materials) or ``.ply`` file.
    allow_external_uris : bool
        By default every glTF buffer/image ``uri`` must be a ``data:`` URI or a relative file
        name inside the scene's folder (else SceneError, before any side file is read), and an
        OBJ ``mtllib`` outside it is ignored with a warning. True also allows absolute paths and
        ``../``. URIs with a scheme (``http:``, ``file:`` ...) are refused either way: nothing
        is ever fetched from a network.
    compute_watertight : bool
        Fill ``SceneObject.watertight`` (every edge shared by exactly two triangles once
        coincident vertices are merged, as trimesh's ``is_watertight``). About 0.5 s per
        million triangles; False leaves every object ``watertight=False``.

    Returns
    -------
    Scene
        One ``SceneObject`` per mesh instance, in a stable order: glTF by node index (then
        primitive), OBJ in file order, PLY one object named after the file.

    Raises
    ------
    SceneError
        One line naming the file: missing, unreadable, unknown extension, malformed, a glTF URI
        that is not allowed, no triangles, non-finite vertices, out-of-range indices.

    Notes
    -----
    Names: glTF node name, else its mesh's name, else ``node<i>``; OBJ ``o``/``g`` names as
    trimesh joins them (``object_group``), else the file stem; PLY the file stem. A name that
    repeats (an instanced mesh, a glTF mesh with several primitives, an OBJ object with several
    materials) gets ``#2``, ``#3`` ... in load order.

    Materials: glTF ``baseColorFactor`` (spec default white) and ``alphaMode``; opacity is the
    factor's alpha for BLEND, 1 for OPAQUE, and for MASK 1 where alpha >= ``alphaCutoff``
    (default 0.5) else 0, which is what a renderer's alpha test does to an untextured surface.
    OBJ: ``Kd`` and opacity ``d`` (or ``1 - Tr``); alpha_mode is BLEND below opacity 1. Textures
    are never decoded. A node transform that mirrors (negative determinant) has its triangles'
    winding reversed so that front faces stay front faces, as glTF requires.
    """
    path = Path(path)
    data = _read_source(path)
    ext = path.suffix.lower()
    warnings: list[str] = []
    if ext in (".glb", ".gltf"):
        instances = _gltf_instances(path, data, ext, allow_external_uris, warnings)
    elif ext == ".obj":
        instances = _obj_instances(path, data, allow_external_uris, warnings)
    else:
        instances = _ply_instances(path, data, warnings)
    scene = _assemble(path, instances, warnings, compute_watertight)
    scene.source = str(path)
    scene.sha256 = hashlib.sha256(data).hexdigest()
    return scene


def _fail(path: Path, reason: str) -> SceneError:
    """A one-line SceneError naming the file."""
    return SceneError(f"{path}: {' '.join(str(reason).split())}")


def _short(exc: BaseException, limit: int = 200) -> str:
    text = " ".join(str(exc).split()) or "no details"
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return f"{type(exc).__name__}: {text}"


def _show(uri: object, limit: int = 60) -> str:
    """A URI quoted for a message, cut short (data URIs and hostile names can be huge)."""
    text = str(uri)
    return repr(text if len(text) <= limit else text[: limit - 3] + "...")


def _read_source(path: Path) -> bytes:
    """The file's bytes, after the checks that need no parsing."""
    try:
        if not path.exists():
            raise _fail(path, "file not found")
        if path.is_dir():
            raise _fail(path, "is a directory, not a scene file")
    except OSError as exc:  # e.g. a parent folder without search permission
        raise _fail(path, f"cannot access ({exc.strerror or exc})") from None
    ext = path.suffix.lower()
    if ext not in SCENE_FORMATS:
        known = ", ".join(sorted(SCENE_FORMATS))
        raise _fail(path, f"unknown scene format '{ext or path.name}' (known: {known})")
    try:
        return path.read_bytes()
    except PermissionError:
        raise _fail(path, "permission denied") from None
    except OSError as exc:
        raise _fail(path, f"cannot read ({exc.strerror or exc})") from None


# --- URIs and the resolver trimesh reads side files through ----------------------------------


def _is_inside(target: str, folder: str) -> bool:
    try:
        return os.path.commonpath([target, folder]) == folder
    except ValueError:  # different drives on Windows
        return False


def _uri_paths(uri: object, folder: str, allow_external: bool) -> list[str]:
    """Local candidate paths of a non-data URI, or ValueError saying why it is refused.

    Both the URI as written and its percent-decoded form are checked (and tried, in that order),
    so ``%2e%2e/`` cannot sneak past. Nothing is opened here.
    """
    if not isinstance(uri, str):
        raise ValueError("is not a string")
    forms = [uri]
    decoded = urllib.parse.unquote(uri)
    if decoded != uri:
        forms.append(decoded)
    paths = []
    for text in forms:
        if "\x00" in text:
            raise ValueError("contains a NUL byte")
        scheme = _SCHEME.match(text)
        if scheme:
            raise ValueError(
                f"has a scheme ('{scheme.group(0)}'); only relative file names and data: URIs are read"
            )
        if text.startswith(("//", "\\\\")):
            raise ValueError("is a network path")
        if text.startswith(("/", "\\")) or os.path.isabs(text):
            if not allow_external:
                raise ValueError("is an absolute path (pass allow_external_uris=True to allow it)")
        # glTF URIs use '/', but Windows exporters write '\': treat both as separators
        target = os.path.normpath(os.path.join(folder, text.replace("\\", "/")))
        if not allow_external and not _is_inside(target, folder):
            raise ValueError(
                "resolves outside the scene's folder (pass allow_external_uris=True to allow it)"
            )
        paths.append(target)
    return paths


class _SideFiles(trimesh.resolvers.Resolver):
    """Serves trimesh exactly the side files that were checked, and nothing else.

    trimesh's own FilePathResolver falls back to the base name of a missing file and would
    open any path it is handed; this one only knows the names in ``allowed``. Everything else
    (textures above all: they are never needed) raises OSError, which trimesh tolerates.
    """

    def __init__(self, file_name: str, allowed: dict[str, list[str]]):
        self.file_name = file_name
        self.allowed = allowed

    def get(self, key):
        for candidate in self.allowed.get(key, ()):
            if os.path.isfile(candidate):
                with open(candidate, "rb") as f:
                    return f.read()
        raise FileNotFoundError(f"'{key}' is not a checked side file")

    def write(self, name, data):
        raise OSError("read-only")

    def namespaced(self, namespace):
        return _SideFiles(self.file_name, {})

    def keys(self):
        return iter(self.allowed)


def _trimesh_scene(path: Path, data: bytes, resolver: _SideFiles, **kwargs) -> "trimesh.Scene":
    """trimesh's Scene for the bytes; any exception it raises becomes a SceneError."""
    fmt = SCENE_FORMATS[path.suffix.lower()]
    file_type = path.suffix.lower()[1:]
    try:
        if hasattr(trimesh, "load_scene"):
            return trimesh.load_scene(
                file_obj=io.BytesIO(data), file_type=file_type, resolver=resolver, process=False, **kwargs
            )
        # trimesh < 4.6 has only the catch-all loader
        return trimesh.load(
            io.BytesIO(data), file_type=file_type, resolver=resolver, force="scene", process=False, **kwargs
        )
    except SceneError:
        raise
    except IndexError as exc:
        if "out of bounds" in str(exc):  # numpy's words: a face named a vertex that isn't there
            raise _fail(path, f"malformed {fmt}: a face index is out of range ({_short(exc)})") from None
        raise _fail(path, f"malformed {fmt} ({_short(exc)})") from None
    except Exception as exc:  # trimesh, json, struct, numpy ...: all mean "malformed"
        raise _fail(path, f"malformed {fmt} ({_short(exc)})") from None


def _walk(tscene: "trimesh.Scene", warnings: list[str]) -> list[tuple[str, np.ndarray, str, object]]:
    """(frame, world transform, geometry name, Trimesh) per mesh node, in graph order.

    Points and lines are dropped with one warning per kind.
    """
    out, skipped = [], {}
    graph = tscene.graph
    for frame in graph.nodes_geometry:
        transform, geom_name = graph[frame]
        geom = tscene.geometry[geom_name]
        if isinstance(geom, trimesh.Trimesh):
            out.append((frame, np.asarray(transform, dtype=np.float64), geom_name, geom))
            continue
        if isinstance(geom, trimesh.PointCloud):
            kind = "point cloud"
        elif hasattr(geom, "entities"):  # Path2D / Path3D (trimesh.path may not import)
            kind = "line set"
        else:
            kind = type(geom).__name__
        skipped.setdefault(kind, []).append(str(geom_name))
    for kind, names in skipped.items():
        shown = ", ".join(names[:5]) + (", ..." if len(names) > 5 else "")
        plural = "s" if len(names) > 1 else ""
        warnings.append(f"skipped {len(names)} {kind}{plural} (only triangles are kept): {shown}")
    return out


# --- glTF ---------------------------------------------------------------------------------------


def _int(value: object, what: str, minimum: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{what} is {value!r}, expected an integer >= {minimum}")
    return value


def _index(value: object, length: int, what: str) -> int:
    value = _int(value, what)
    if value >= length:
        raise ValueError(f"{what} is {value}, but there are only {length}")
    return value


def _list(header: dict, key: str) -> list:
    value = header.get(key, [])
    if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
        raise ValueError(f"'{key}' is not a list of objects")
    return value


def _parse_glb(path: Path, data: bytes) -> tuple[dict, bytes | None]:
    """The JSON chunk (parsed) and the BIN chunk of a .glb."""
    if len(data) < 12:
        raise _fail(path, f"truncated .glb: {len(data)} bytes, shorter than the 12-byte header")
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    if magic != _GLB_MAGIC:
        raise _fail(path, f"not a .glb file (starts with {magic!r}, expected b'glTF')")
    if version != 2:
        raise _fail(path, f"glTF binary version {version} is not supported (only 2)")
    if length > len(data):
        raise _fail(path, f"truncated .glb: the header says {length} bytes, the file has {len(data)}")
    chunks, offset = [], 12
    while offset < length:
        if offset + 8 > length:
            raise _fail(path, f"truncated .glb: chunk header at byte {offset} runs past the end ({length})")
        chunk_length, chunk_type = struct.unpack_from("<II", data, offset)
        offset += 8
        if offset + chunk_length > length:
            raise _fail(
                path, f"truncated .glb: chunk {len(chunks)} needs {chunk_length} bytes at byte "
                f"{offset}, the file ends at {length}"
            )
        chunks.append((chunk_type, data[offset : offset + chunk_length]))
        offset += chunk_length
    if not chunks or chunks[0][0] != _GLB_JSON:
        raise _fail(path, "malformed .glb: the first chunk is not JSON")
    header = _parse_json(path, chunks[0][1])
    binary = chunks[1][1] if len(chunks) > 1 and chunks[1][0] == _GLB_BIN else None
    return header, binary


def _parse_json(path: Path, raw: bytes) -> dict:
    try:
        header = json.loads(raw.decode("utf-8-sig"))
    except UnicodeDecodeError as exc:
        raise _fail(path, f"invalid JSON: not UTF-8 (byte {exc.start})") from None
    except json.JSONDecodeError as exc:
        raise _fail(path, f"invalid JSON (line {exc.lineno} column {exc.colno}: {exc.msg})") from None
    except (ValueError, RecursionError) as exc:
        raise _fail(path, f"invalid JSON ({_short(exc)})") from None
    if not isinstance(header, dict):
        raise _fail(path, "invalid glTF: the JSON is not an object")
    asset = header.get("asset", {})
    version = asset.get("version", "2.0") if isinstance(asset, dict) else "2.0"
    if not str(version).startswith("2"):
        raise _fail(path, f"glTF version {version} is not supported (only 2.x)")
    return header


def _check_gltf(
    path: Path, header: dict, binary: bytes | None, glb: bool, allow_external: bool
) -> tuple[dict[str, list[str]], dict[str, int]]:
    """Refuse what must not reach trimesh; return the checked buffer files (uri -> paths).

    Checks, before anything but the scene file itself is read: every buffer/image URI (see
    ``_uri_paths``), buffer sizes against the files and data URIs that back them, bufferViews
    against buffers, accessors against bufferViews, the indices primitives use. Also returns
    the count of primitives per mode trimesh drops (fans, line loops/strips).
    """
    folder = os.path.abspath(path.parent)
    buffers = _list(header, "buffers")
    allowed: dict[str, list[str]] = {}
    for kind in ("buffers", "images"):
        for i, item in enumerate(_list(header, kind)):
            if "uri" not in item:
                continue
            uri = item["uri"]
            if isinstance(uri, str) and uri[:5].lower() == "data:":
                continue
            try:
                paths = _uri_paths(uri, folder, allow_external)
            except ValueError as exc:
                raise _fail(path, f"{kind[:-1]} {i} uri {_show(uri)} {exc}") from None
            if kind == "buffers":
                allowed[uri] = paths

    # what each buffer really holds (stat and base64 length only: nothing else is read)
    declared, actual = [], []
    for i, buf in enumerate(buffers):
        declared.append(_int(buf.get("byteLength"), f"buffer {i} byteLength"))
        uri = buf.get("uri")
        if uri is None:
            if not (glb and i == 0):
                raise ValueError(f"buffer {i} has no uri")
            if binary is None:
                raise ValueError("buffer 0 has no uri and the .glb has no BIN chunk")
            actual.append(len(binary))
            where = "the BIN chunk"
        elif uri[:5].lower() == "data:":
            head, sep, payload = uri.partition(",")
            if not sep or not head.lower().endswith(";base64"):
                raise ValueError(f"buffer {i}: only base64 data: URIs are supported")
            try:
                actual.append(len(base64.b64decode(payload)))
            except (binascii.Error, ValueError):
                raise ValueError(f"buffer {i}: invalid base64 data") from None
            where = "its data: URI"
        else:
            found = [p for p in allowed[uri] if os.path.isfile(p)]
            if not found:
                raise _fail(path, f"buffer {i} file {_show(uri)} not found (looked in {folder})")
            actual.append(os.path.getsize(found[0]))
            where = _show(uri)
        if actual[-1] < declared[-1]:
            raise _fail(
                path, f"buffer {i}: {where} has {actual[-1]} bytes, but byteLength says "
                f"{declared[-1]} (truncated or wrong file?)"
            )

    views = _list(header, "bufferViews")
    view_length = []
    for j, view in enumerate(views):
        b = _index(view.get("buffer"), len(buffers), f"bufferView {j} buffer")
        start = _int(view.get("byteOffset", 0), f"bufferView {j} byteOffset")
        length = _int(view.get("byteLength"), f"bufferView {j} byteLength")
        if "byteStride" in view:
            _int(view["byteStride"], f"bufferView {j} byteStride", minimum=1)
        if start + length > declared[b]:
            raise _fail(
                path, f"bufferView {j} (bytes {start}..{start + length}) runs past the end of "
                f"buffer {b} ({declared[b]} bytes)"
            )
        view_length.append(length)

    accessors = _list(header, "accessors")
    sparse = set()
    for k, acc in enumerate(accessors):
        component = _COMPONENT_BYTES.get(acc.get("componentType"))
        components = _TYPE_COMPONENTS.get(acc.get("type"))
        if component is None or components is None:
            raise ValueError(
                f"accessor {k} has componentType {acc.get('componentType')!r} / type {acc.get('type')!r}"
            )
        count = _int(acc.get("count"), f"accessor {k} count")
        element = component * components
        if "sparse" in acc:
            sparse.add(k)
        if "bufferView" not in acc:
            if count * element > _MAX_ZERO_ACCESSOR_BYTES:
                raise _fail(path, f"accessor {k}: {count} elements without a bufferView is absurd")
            continue
        j = _index(acc["bufferView"], len(views), f"accessor {k} bufferView")
        stride = views[j].get("byteStride") or element
        offset = _int(acc.get("byteOffset", 0), f"accessor {k} byteOffset")
        needed = offset + (count - 1) * stride + element if count else offset
        if needed > view_length[j]:
            raise _fail(
                path, f"accessor {k} ({count} x {element} bytes, stride {stride}, offset {offset}) "
                f"needs {needed} bytes, past the end of bufferView {j} ({view_length[j]} bytes)"
            )

    meshes = _list(header, "meshes")
    materials = _list(header, "materials")
    skipped_modes: dict[str, int] = {}
    for m, mesh in enumerate(meshes):
        prims = mesh.get("primitives")
        if not isinstance(prims, list) or not all(isinstance(p, dict) for p in prims):
            raise ValueError(f"mesh {m} primitives is not a list of objects")
        for p, prim in enumerate(prims):
            mode = _int(prim.get("mode", 4), f"mesh {m} primitive {p} mode")
            if "material" in prim:
                _index(prim["material"], len(materials), f"mesh {m} primitive {p} material")
            if mode not in _GLTF_MODES_READ:
                name = _GLTF_MODE_NAMES.get(mode, f"mode {mode}")
                skipped_modes[name] = skipped_modes.get(name, 0) + 1
                continue
            attributes = prim.get("attributes")
            if not isinstance(attributes, dict) or "POSITION" not in attributes:
                raise ValueError(f"mesh {m} primitive {p} has no POSITION attribute")
            used = [attributes["POSITION"]] + ([prim["indices"]] if "indices" in prim else [])
            for name, a, kind in zip(("POSITION", "indices"), used, ("VEC3", "SCALAR")):
                _index(a, len(accessors), f"mesh {m} primitive {p} {name} accessor")
                if accessors[a].get("type") != kind:
                    got = accessors[a].get("type")
                    raise ValueError(f"mesh {m} primitive {p} {name} accessor {a} is {got!r}, not {kind}")
                if a in sparse:
                    raise _fail(path, f"mesh {m} primitive {p}: sparse {name} accessors are not supported")
    for i, node in enumerate(_list(header, "nodes")):
        if "mesh" in node:
            _index(node["mesh"], len(meshes), f"node {i} mesh")
        for c in node.get("children", []):
            _index(c, len(header.get("nodes", [])), f"node {i} child")
    required = header.get("extensionsRequired", [])
    if "EXT_meshopt_compression" in required or "KHR_meshopt_compression" in required:
        raise _fail(path, "meshopt-compressed geometry is not supported")
    if "KHR_draco_mesh_compression" in required and importlib.util.find_spec("DracoPy") is None:
        raise _fail(path, "draco-compressed geometry needs the DracoPy package (pip install DracoPy)")
    return allowed, skipped_modes


def _gltf_material(header: dict, mesh: int, prim: int) -> tuple:
    """(base_color, opacity, alpha_mode) of one primitive, straight from the JSON.

    Read from the JSON rather than trimesh's PBRMaterial, which keeps colours as uint8 (an
    alpha of 0.3 would come back as 0.298) and would decode the textures.
    """
    primitive = header["meshes"][mesh]["primitives"][prim]
    if "material" not in primitive:
        return _GLTF_DEFAULT
    material = header["materials"][primitive["material"]]
    pbr = material.get("pbrMetallicRoughness", {})
    factor = pbr.get("baseColorFactor", [1.0, 1.0, 1.0, 1.0]) if isinstance(pbr, dict) else None
    try:
        color = tuple(float(c) for c in np.clip(np.asarray(factor, dtype=np.float64).reshape(4), 0.0, 1.0))
    except (TypeError, ValueError):
        color = _GLTF_DEFAULT[0]
    mode = str(material.get("alphaMode") or "OPAQUE").upper()
    if mode == "BLEND":
        opacity = color[3]
    elif mode == "MASK":
        cutoff = material.get("alphaCutoff", 0.5)
        cutoff = float(cutoff) if isinstance(cutoff, (int, float)) else 0.5
        opacity = 1.0 if color[3] >= cutoff else 0.0
    else:
        mode, opacity = "OPAQUE", 1.0
    return color, float(opacity), mode


#: glTF normalized integer component types -> the divisor that maps them to [-1, 1] or [0, 1].
_NORMALISED_DIVISOR = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0}


def _denormalise(values: np.ndarray, component_type: int) -> np.ndarray:
    """Normalized integer accessor values as floats (glTF 2.0 spec 3.11, 'normalized')."""
    divisor = _NORMALISED_DIVISOR.get(component_type)
    if divisor is None:
        return values
    return np.maximum(np.asarray(values, dtype=np.float64) / divisor, -1.0)


def _gltf_frames(header: dict, base_frame: str) -> dict[str, int]:
    """trimesh's frame name -> glTF node index.

    trimesh names node frames ``name`` (else ``str(index)``) made unique with
    ``trimesh.util.unique_name`` in node order; this repeats that with the same function.
    """
    from trimesh.util import unique_name

    name_index: dict[str, int] = {}
    counts: dict = {}
    for i, node in enumerate(header.get("nodes", [])):
        name_index[unique_name(node.get("name", str(i)), name_index, counts=counts)] = i
    names = {i: n for n, i in name_index.items()}
    if base_frame in name_index:
        names[name_index[base_frame]] = unique_name(base_frame, set(names.values()))
    return {n: i for i, n in names.items()}


def _gltf_primitives(header: dict) -> dict[str, tuple[int, int]]:
    """trimesh's geometry name -> (mesh index, primitive index), by the same naming rule."""
    from trimesh.util import unique_name

    added: dict[str, tuple[int, int]] = {}
    counts: dict = {}
    for m, mesh in enumerate(header.get("meshes", [])):
        for p, prim in enumerate(mesh.get("primitives", [])):
            name = unique_name(mesh.get("name", "GLTF"), added, counts=counts)
            if prim.get("mode", 4) in _GLTF_MODES_READ:
                added[name] = (m, p)
    return added


def _gltf_instances(
    path: Path, data: bytes, ext: str, allow_external: bool, warnings: list[str]
) -> list[_Instance]:
    """One _Instance per (node, triangle primitive), sorted by node index then primitive."""
    glb = ext == ".glb"
    header, binary = _parse_glb(path, data) if glb else (_parse_json(path, data), None)
    try:
        allowed, skipped_modes = _check_gltf(path, header, binary, glb, allow_external)
    except SceneError:
        raise
    except ValueError as exc:  # a field out of range, worded by the checks
        raise _fail(path, f"malformed glTF: {exc}") from None
    except Exception as exc:  # a field of the wrong type (a number where a list belongs ...)
        raise _fail(path, f"malformed glTF ({_short(exc)})") from None
    for mode, n in skipped_modes.items():
        warnings.append(f"skipped {n} {mode} primitive{'s' if n > 1 else ''} (not triangles or lines)")
    if "EXT_mesh_gpu_instancing" in header.get("extensionsUsed", []):
        warnings.append("EXT_mesh_gpu_instancing ignored: each instanced mesh is placed once, at its node")

    # materials come from the JSON, so trimesh need not build them (nor decode any texture)
    tscene = _trimesh_scene(path, data, _SideFiles(path.name, allowed), skip_materials=True)
    try:
        meshes, nodes = header.get("meshes", []), header.get("nodes", [])
        accessors = header.get("accessors", [])
        frames = _gltf_frames(header, tscene.graph.base_frame)
        primitives = _gltf_primitives(header)
        parents = tscene.graph.transforms.parents
        found = []
        for order, (frame, transform, geom_name, geom) in enumerate(_walk(tscene, warnings)):
            # a multi-primitive mesh hangs one extra frame per primitive under its node's frame
            node = frames.get(frame, frames.get(parents.get(frame)))
            mesh_prim = primitives.get(geom_name)
            vertices = geom.vertices
            position = None
            if mesh_prim is not None:
                primitive = meshes[mesh_prim[0]]["primitives"][mesh_prim[1]]
                position = accessors[primitive["attributes"]["POSITION"]]
                if position["count"] != len(vertices) or (
                    node is not None and nodes[node].get("mesh") != mesh_prim[0]
                ):  # the naming rule did not match: don't guess
                    mesh_prim = position = None
            if mesh_prim is None:
                material = _GLTF_DEFAULT
                warnings.append(f"material of '{geom_name}' not identified; using the glTF default")
            else:
                material = _gltf_material(header, *mesh_prim)
            if position is not None and position.get("normalized"):
                # KHR_mesh_quantization: trimesh leaves normalized integers unscaled
                vertices = _denormalise(vertices, position["componentType"])
            name = None
            if node is not None:
                name = nodes[node].get("name")
                if not (isinstance(name, str) and name):
                    mesh_index = nodes[node].get("mesh", mesh_prim[0] if mesh_prim else None)
                    mesh_name = meshes[mesh_index].get("name") if mesh_index is not None else None
                    name = mesh_name if isinstance(mesh_name, str) and mesh_name else f"node{node}"
            key = (node if node is not None else len(nodes), order)
            found.append((key, _Instance(name or str(geom_name), transform, vertices, geom.faces, material)))
    except SceneError:
        raise
    except Exception as exc:
        raise _fail(path, f"malformed glTF ({_short(exc)})") from None
    found.sort(key=lambda item: item[0])
    return [inst for _, inst in found]


# --- OBJ -----------------------------------------------------------------------------------------

_DEFAULT_MATERIAL = ((0.8, 0.8, 0.8, 1.0), 1.0, "OPAQUE")


def _parse_mtl(text: str) -> dict[str, dict[str, object]]:
    """``newmtl`` name -> {'Kd': (r, g, b), 'd': float, 'Tr': float}; other lines are ignored.

    trimesh keeps ``d`` as an unparsed string and drops the meaning of ``Tr``, so the few
    lines that matter here are read directly.
    """
    materials: dict[str, dict[str, object]] = {}
    current = None
    for line in text.splitlines():
        parts = line.split()
        if len(parts) < 2:
            continue
        key = parts[0].lower()
        if key == "newmtl":
            current = materials.setdefault(" ".join(parts[1:]), {})
            continue
        if current is None:
            continue
        try:
            if key == "kd" and len(parts) >= 4:
                current["Kd"] = tuple(float(x) for x in parts[1:4])
            elif key == "d":
                current["d"] = float(parts[1])
            elif key == "tr":
                current["Tr"] = float(parts[1])
        except ValueError:
            continue  # a malformed number: keep the defaults, as renderers do
    return materials


def _obj_material(entry: dict | None, fallback: object) -> tuple:
    """(base_color, opacity, alpha_mode) from a parsed .mtl entry (or trimesh's material)."""
    if entry is None:
        if fallback is None:
            return _DEFAULT_MATERIAL
        # only trimesh knew this material: its uint8 diffuse and raw kwargs
        rgb = tuple(_normalise_color(getattr(fallback, "diffuse", None))[:3])
        entry = {"Kd": rgb}
        d = getattr(fallback, "kwargs", {}).get("d")
        try:
            entry["d"] = float(d[0] if isinstance(d, (list, tuple)) else d)
        except (TypeError, ValueError, IndexError):
            pass
    rgb = entry.get("Kd", _DEFAULT_MATERIAL[0][:3])
    if "d" in entry:
        opacity = float(entry["d"])
    elif "Tr" in entry:
        opacity = 1.0 - float(entry["Tr"])
    else:
        opacity = 1.0
    # a NaN in a .mtl means nothing sensible: opaque, default grey
    opacity = float(np.clip(np.nan_to_num(opacity, nan=1.0), 0.0, 1.0))
    rgb = np.clip(np.nan_to_num(np.asarray(rgb, dtype=np.float64), nan=0.8), 0.0, 1.0)
    color = tuple(float(c) for c in rgb) + (opacity,)
    return color, opacity, ("BLEND" if opacity < 1.0 else "OPAQUE")


def _normalise_color(value: object) -> tuple[float, ...]:
    """RGBA in 0..1 from trimesh's colours, which are uint8 0..255 or floats 0..1."""
    if value is None:
        return _DEFAULT_MATERIAL[0]
    arr = np.asarray(value).reshape(-1)
    if arr.dtype.kind in "ui":
        arr = arr.astype(np.float64) / 255.0
    arr = np.clip(arr.astype(np.float64), 0.0, 1.0)
    if len(arr) == 3:
        arr = np.append(arr, 1.0)
    return tuple(float(c) for c in arr[:4])


def _obj_instances(path: Path, data: bytes, allow_external: bool, warnings: list[str]) -> list[_Instance]:
    """One _Instance per (object, group, material) piece trimesh splits the OBJ into, file order."""
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:  # exporters on Windows write latin-1 names and comments
        text = data.decode("latin-1")
    text = text.replace("\r\n", "\n")
    folder = os.path.abspath(path.parent)
    # trimesh reads only the first 'mtllib', taking the rest of its line as one file name
    first = text.find("mtllib")
    first_name = None
    if first >= 0:
        end = text.find("\n", first)
        first_name = text[first + 6 : end if end >= 0 else len(text)].strip()
    libraries = re.findall(r"^[ \t]*mtllib[ \t]+(.+?)[ \t]*$", text, flags=re.M)
    declared = set(libraries)  # real mtllib lines: the only ones worth a warning
    if first_name and first_name not in declared:
        libraries.insert(0, first_name)
    usemtl = set(re.findall(r"^[ \t]*usemtl[ \t]+(.+?)[ \t]*$", text, flags=re.M))

    allowed: dict[str, list[str]] = {}
    mtl: dict[str, dict] = {}
    first_count = 0
    for lib in libraries:
        try:
            paths = _uri_paths(lib, folder, allow_external)
        except ValueError as exc:
            if lib in declared:
                warnings.append(f"material library {_show(lib)} ignored: it {exc}")
            continue
        found = [p for p in paths if os.path.isfile(p)]
        if not found:
            if lib in declared:
                warnings.append(f"material library {_show(lib)} not found; default materials used")
            continue
        try:
            with open(found[0], "rb") as f:
                parsed = _parse_mtl(f.read().decode("utf-8", errors="replace"))
        except OSError as exc:
            warnings.append(f"material library {_show(lib)} unreadable ({exc.strerror or exc})")
            continue
        allowed[lib] = paths
        for name, entry in parsed.items():
            mtl.setdefault(name, entry)
        if lib == first_name:
            first_count = len(parsed)

    # split by 'o' and 'g', and by material so each piece has one material
    # hand trimesh the text as UTF-8: it chokes on other encodings (latin-1 comments are common)
    tscene = _trimesh_scene(
        path, text.encode("utf-8"), _SideFiles(path.name, allowed),
        split_objects=True, split_groups=True, group_material=True,
    )
    try:
        walked = _walk(tscene, warnings)
        instances = []
        # trimesh builds OBJ geometry by popping chunks off the end: reversed is file order
        for frame, transform, geom_name, geom in reversed(walked):
            material = getattr(getattr(geom, "visual", None), "material", None)
            mname = getattr(material, "name", None) if material is not None else None
            name = str(geom_name)
            # with more than one material trimesh appends '_<material>' to the object/group
            # name; the material is kept separately, so take it off again
            if first_count > 1:
                candidates = [mname] if mname else sorted(usemtl - set(mtl), key=len, reverse=True)
                for c in candidates:
                    if name == c:
                        name = ""
                        break
                    if name.endswith("_" + c):
                        name = name[: -len(c) - 1]
                        break
            if name in ("", path.name):
                name = path.stem
            entry = mtl.get(mname) if mname else None
            instances.append(
                _Instance(name, transform, geom.vertices, geom.faces,
                          _obj_material(entry, material if (mname and entry is None) else None))
            )
    except SceneError:
        raise
    except Exception as exc:
        raise _fail(path, f"malformed OBJ ({_short(exc)})") from None
    return instances


# --- PLY -----------------------------------------------------------------------------------------


def _ply_instances(path: Path, data: bytes, warnings: list[str]) -> list[_Instance]:
    """The PLY's mesh, named after the file."""
    tscene = _trimesh_scene(path, data, _SideFiles(path.name, {}))
    try:
        return [
            _Instance(path.stem, transform, geom.vertices, geom.faces, _DEFAULT_MATERIAL)
            for frame, transform, geom_name, geom in _walk(tscene, warnings)
        ]
    except Exception as exc:
        raise _fail(path, f"malformed PLY ({_short(exc)})") from None


# --- joining -------------------------------------------------------------------------------------


def _unique_names(names: list[str]) -> list[str]:
    """Suffix repeats with #2, #3 ... (skipping any that the file already uses)."""
    taken = set(names)
    seen: set[str] = set()
    counts: dict[str, int] = {}
    out = []
    for name in names:
        if name not in seen:
            seen.add(name)
            out.append(name)
            continue
        k = counts.get(name, 1)
        while True:
            k += 1
            candidate = f"{name}#{k}"
            if candidate not in taken and candidate not in seen:
                break
        counts[name] = k
        seen.add(candidate)
        out.append(candidate)
    return out


def _watertight(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """trimesh's ``merge_vertices()`` + ``is_watertight``, vectorised without building a Trimesh.

    Positions are rounded to 1e-8 (trimesh.tol.merge) and merged; the mesh is watertight when
    every undirected edge belongs to exactly two triangles. About 3x faster than trimesh on a
    million triangles; tests compare the two.
    """
    if len(faces) == 0:
        return False
    # unreferenced vertices may join groups but no edge names them, so merge them all
    digits = _MERGE_DIGITS
    extent = float(np.abs(vertices).max()) if len(vertices) else 0.0
    if extent * 10.0**digits > 2.0**62:  # keep the rounded keys inside int64
        digits = int(np.floor(np.log10(2.0**62 / extent)))
    keys = np.round(vertices * 10.0**digits).astype(np.int64)
    order = np.lexsort(keys.T[::-1])
    sorted_keys = keys[order]
    new = np.ones(len(keys), dtype=bool)
    new[1:] = np.any(sorted_keys[1:] != sorted_keys[:-1], axis=1)
    merged = np.empty(len(keys), dtype=np.int64)
    merged[order] = np.cumsum(new) - 1
    a = merged[faces]
    b = a[:, [1, 2, 0]]
    code = np.minimum(a, b) * (int(merged.max()) + 1) + np.maximum(a, b)
    code = np.sort(code.reshape(-1))
    if len(code) % 2:
        return False
    # sorted, every edge exactly twice: equal pairs, and no pair equal to the next one
    pairs = code.reshape(-1, 2)
    return bool(np.all(pairs[:, 0] == pairs[:, 1]) and np.all(pairs[1:, 0] != pairs[:-1, 0]))


def _count_zero_area(vertices: np.ndarray, faces: np.ndarray) -> int:
    """How many triangles have an exactly zero cross product (repeated or collinear corners)."""
    a = vertices[faces[:, 0]]
    e1 = vertices[faces[:, 1]] - a
    e2 = vertices[faces[:, 2]] - a
    # np.cross is several times slower than writing out the three components
    nonzero = e1[:, 1] * e2[:, 2] != e1[:, 2] * e2[:, 1]
    nonzero |= e1[:, 2] * e2[:, 0] != e1[:, 0] * e2[:, 2]
    nonzero |= e1[:, 0] * e2[:, 1] != e1[:, 1] * e2[:, 0]
    return int(len(faces) - np.count_nonzero(nonzero))


def _assemble(path: Path, instances: list[_Instance], warnings: list[str], compute_watertight: bool) -> Scene:
    """Transform, check and join the instances into one Scene."""
    kept: list[tuple[_Instance, np.ndarray, np.ndarray]] = []  # (instance, world vertices, local faces)
    for inst in instances:
        v = np.asarray(inst.vertices, dtype=np.float64)
        f = np.asarray(inst.faces, dtype=np.int64)
        if f.size == 0:
            warnings.append(f"object '{inst.name}' has no triangles; skipped")
            continue
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
            raise _fail(path, f"object '{inst.name}': vertices {v.shape} / faces {f.shape} are not (N, 3)")
        if f.min() < 0 or f.max() >= len(v):
            bad = int(np.count_nonzero((f < 0) | (f >= len(v))))
            valid = f"valid 0..{len(v) - 1}" if len(v) else "the object has no vertices"
            raise _fail(
                path, f"object '{inst.name}': {bad} vertex indices out of range "
                f"({valid}, found {int(f.min())}..{int(f.max())})"
            )
        t = inst.transform
        if not np.array_equal(t, np.eye(4)):
            v = v @ t[:3, :3].T + t[:3, 3]
            if np.linalg.det(t[:3, :3]) < 0:  # a mirror: keep front faces front
                f = f[:, [0, 2, 1]]
        kept.append((inst, v, f))
    if not kept:
        skipped = [w for w in warnings if w.startswith(("skipped", "object"))]
        detail = "; ".join(skipped) if skipped else "the file holds no faces"
        raise _fail(path, f"no triangles ({detail})")

    offsets = np.cumsum([0] + [len(v) for _, v, _ in kept])
    vertices = np.concatenate([v for _, v, _ in kept])
    faces = np.concatenate([f + offsets[i] for i, (_, _, f) in enumerate(kept)])
    bad = int(np.count_nonzero(~np.isfinite(vertices).all(axis=1)))
    if bad:
        raise _fail(path, f"{bad} vertices are not finite (NaN or inf)")

    degenerate = _count_zero_area(vertices, faces)
    if degenerate:
        warnings.append(f"{degenerate} zero-area triangles kept (surface and solid modes skip them; conservative mode sets the voxels they touch)")

    names = _unique_names([inst.name for inst, _, _ in kept])
    counts = [len(f) for _, _, f in kept]
    face_object = np.repeat(np.arange(len(kept), dtype=np.int32), counts)
    objects, first = [], 0
    for i, ((inst, v, f), name) in enumerate(zip(kept, names)):
        color, opacity, mode = inst.material
        tight = _watertight(v, f) if compute_watertight else False
        objects.append(SceneObject(i, name, first, len(f), tuple(color), float(opacity), mode, tight))
        first += len(f)
    return Scene(vertices, faces, face_object, objects, warnings=warnings)
