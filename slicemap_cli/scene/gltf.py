"""glTF 2.0 scenes (.gltf, .glb): validation first, then one Instance per primitive.

``gltf_instances`` splits a .glb into its JSON and BIN chunks (or parses a .gltf), checks the
JSON against what must not reach trimesh (URIs by the sandbox rules, buffers, bufferViews,
accessors, primitives, nodes, compression extensions: ``_check_gltf``). The common file is then
read straight into numpy by ``gltf_direct`` (no trimesh import, bitwise what trimesh gives);
anything that reader leaves alone goes to trimesh, which builds the geometry, and its frames and
geometries are matched back to glTF nodes and primitives by trimesh's own naming rule. Either
way names and materials come from the JSON, and TRIANGLE_FAN primitives (which trimesh skips)
are fanned into triangles: the direct reader fans them itself, the trimesh path hands trimesh a
copy of the JSON where each fan is a TRIANGLES primitive over the fanned indices
(``_fans_as_triangles``).
"""
from __future__ import annotations

import base64
import binascii
import importlib.util
import json
import os
import struct
from typing import Any
from pathlib import Path

import numpy as np

from ..errors import SceneError
from .glb import GLB_BIN, GLB_JSON, GLB_MAGIC, parse_glb, parse_json
from .gltf_direct import Placement, direct_placements, fan_indices, fan_vertex_count
from .messages import fail, quote_uri, short_error
from .model import Instance
from .sandbox import mesh_nodes, trimesh_scene, uri_paths

#: glTF componentType -> bytes, and accessor type -> components.
_COMPONENT_BYTES = {5120: 1, 5121: 1, 5122: 2, 5123: 2, 5125: 4, 5126: 4}
_TYPE_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
#: Primitive modes read into geometry: points and lines (dropped later with a warning), triangles,
#: strips, and fans (of 3 or more vertices); the rest are skipped.
_GLTF_MODES_READ = {0, 1, 4, 5, 6}
_FAN = 6
_SHORT_FAN = "short TRIANGLE_FAN"
_GLTF_MODE_NAMES = {2: "LINE_LOOP", 3: "LINE_STRIP", 6: "TRIANGLE_FAN"}
#: An accessor without a bufferView is allocated as zeros: refuse absurd ones before numpy tries.
_MAX_ZERO_ACCESSOR_BYTES = 1 << 30
#: glTF's default material (spec 3.9.2): white, opaque.
_GLTF_DEFAULT = ((1.0, 1.0, 1.0, 1.0), 1.0, "OPAQUE")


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


def _check_gltf(
    path: Path, header: dict, binary: bytes | None, glb: bool, allow_external: bool
) -> tuple[dict[str, list[str]], dict[str, int]]:
    """Refuse what must not reach trimesh; return the checked buffer files (uri -> paths).

    Checks, before anything but the scene file itself is read: every buffer/image URI (see
    ``uri_paths``), buffer sizes against the files and data URIs that back them, bufferViews
    against buffers, accessors against bufferViews, the indices primitives use. Also returns
    the count of primitives per mode trimesh drops (fans, line loops/strips).

    The checks run in this order and each stops at the first problem, so a file with several
    gets the same message every time.
    """
    folder = os.path.abspath(path.parent)
    buffers = _list(header, "buffers")
    allowed = _check_uris(path, header, folder, allow_external)
    declared = _check_buffers(path, buffers, allowed, binary, glb, folder)
    views, view_length = _check_buffer_views(path, header, buffers, declared)
    accessors, sparse = _check_accessors(path, header, views, view_length)
    meshes, skipped_modes = _check_meshes(path, header, accessors, sparse)
    _check_nodes(header, meshes)
    _check_extensions(path, header)
    return allowed, skipped_modes


def _check_uris(path: Path, header: dict, folder: str, allow_external: bool) -> dict[str, list[str]]:
    """Every buffer and image URI against the sandbox rules; the buffer files (uri -> paths)."""
    allowed: dict[str, list[str]] = {}
    for kind in ("buffers", "images"):
        for i, item in enumerate(_list(header, kind)):
            if "uri" not in item:
                continue
            uri = item["uri"]
            if isinstance(uri, str) and uri[:5].lower() == "data:":
                continue
            try:
                paths = uri_paths(uri, folder, allow_external)
            except ValueError as exc:
                raise fail(path, f"{kind[:-1]} {i} uri {quote_uri(uri)} {exc}") from None
            if kind == "buffers":
                allowed[uri] = paths
    return allowed


def _check_buffers(
    path: Path, buffers: list, allowed: dict[str, list[str]], binary: bytes | None, glb: bool, folder: str
) -> list[int]:
    """Each buffer's byteLength against what really backs it; the declared lengths.

    Only a stat and the base64 length: nothing else is read.
    """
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
                raise fail(path, f"buffer {i} file {quote_uri(uri)} not found (looked in {folder})")
            actual.append(os.path.getsize(found[0]))
            where = quote_uri(uri)
        if actual[-1] < declared[-1]:
            raise fail(
                path, f"buffer {i}: {where} has {actual[-1]} bytes, but byteLength says "
                f"{declared[-1]} (truncated or wrong file?)"
            )
    return declared


def _check_buffer_views(path: Path, header: dict, buffers: list, declared: list[int]) -> tuple[list, list[int]]:
    """Each bufferView inside its buffer; the views and their byte lengths."""
    views = _list(header, "bufferViews")
    view_length = []
    for j, view in enumerate(views):
        b = _index(view.get("buffer"), len(buffers), f"bufferView {j} buffer")
        start = _int(view.get("byteOffset", 0), f"bufferView {j} byteOffset")
        length = _int(view.get("byteLength"), f"bufferView {j} byteLength")
        if "byteStride" in view:
            _int(view["byteStride"], f"bufferView {j} byteStride", minimum=1)
        if start + length > declared[b]:
            raise fail(
                path, f"bufferView {j} (bytes {start}..{start + length}) runs past the end of "
                f"buffer {b} ({declared[b]} bytes)"
            )
        view_length.append(length)
    return views, view_length


def _check_accessors(path: Path, header: dict, views: list, view_length: list[int]) -> tuple[list, set[int]]:
    """Each accessor's type and extent inside its bufferView; the accessors and the sparse ones."""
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
                raise fail(path, f"accessor {k}: {count} elements without a bufferView is absurd")
            continue
        j = _index(acc["bufferView"], len(views), f"accessor {k} bufferView")
        stride = views[j].get("byteStride") or element
        offset = _int(acc.get("byteOffset", 0), f"accessor {k} byteOffset")
        needed = offset + (count - 1) * stride + element if count else offset
        if needed > view_length[j]:
            raise fail(
                path, f"accessor {k} ({count} x {element} bytes, stride {stride}, offset {offset}) "
                f"needs {needed} bytes, past the end of bufferView {j} ({view_length[j]} bytes)"
            )
    return accessors, sparse


def _check_meshes(path: Path, header: dict, accessors: list, sparse: set[int]) -> tuple[list, dict[str, int]]:
    """Each primitive's mode, material and accessors; the meshes and the skipped-mode counts."""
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
            _check_primitive_accessors(path, m, p, prim, accessors, sparse)
            if mode == _FAN and fan_vertex_count(header, prim) < 3:
                skipped_modes[_SHORT_FAN] = skipped_modes.get(_SHORT_FAN, 0) + 1
    return meshes, skipped_modes


def _check_primitive_accessors(path: Path, m: int, p: int, prim: dict, accessors: list, sparse: set[int]) -> None:
    """A triangle or line primitive's POSITION (VEC3) and indices (SCALAR) accessors."""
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
            raise fail(path, f"mesh {m} primitive {p}: sparse {name} accessors are not supported")


def _check_nodes(header: dict, meshes: list) -> None:
    """Each node's mesh and children are indices that exist."""
    for i, node in enumerate(_list(header, "nodes")):
        if "mesh" in node:
            _index(node["mesh"], len(meshes), f"node {i} mesh")
        for c in node.get("children", []):
            _index(c, len(header.get("nodes", [])), f"node {i} child")


def _check_extensions(path: Path, header: dict) -> None:
    """Refuse compressed geometry that cannot be decoded: meshopt always, draco without DracoPy."""
    required = header.get("extensionsRequired", [])
    if "EXT_meshopt_compression" in required or "KHR_meshopt_compression" in required:
        raise fail(path, "meshopt-compressed geometry is not supported")
    if "KHR_draco_mesh_compression" in required and importlib.util.find_spec("DracoPy") is None:
        raise fail(path, "draco-compressed geometry needs the DracoPy package (pip install DracoPy)")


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
            mode = prim.get("mode", 4)
            if mode in _GLTF_MODES_READ and mode != _FAN:  # trimesh skips the fans it is handed
                added[name] = (m, p)
    return added


def _json_starts_with_bom(data: bytes, glb: bool) -> bool:
    """Does the JSON (a .glb's first chunk) start with a UTF-8 byte-order mark?"""
    return (data[20:23] if glb else data[:3]) == b"\xef\xbb\xbf"


def _placed_instance(header: dict, placed: Placement) -> Instance:
    """The Instance of a directly read primitive: the trimesh path's name, material and scaling."""
    node = header["nodes"][placed.node]
    name = node.get("name")
    if not (isinstance(name, str) and name):
        mesh_name = header["meshes"][placed.mesh].get("name")
        name = mesh_name if isinstance(mesh_name, str) and mesh_name else f"node{placed.node}"
    primitive = header["meshes"][placed.mesh]["primitives"][placed.primitive]
    position = header["accessors"][primitive["attributes"]["POSITION"]]
    vertices = placed.vertices
    if position.get("normalized"):  # KHR_mesh_quantization
        vertices = _denormalise(vertices, position["componentType"])
    material = _gltf_material(header, placed.mesh, placed.primitive)
    return Instance(name, placed.transform, vertices, placed.faces, material, source=(placed.mesh, placed.primitive))


def _fans_as_triangles(
    header: dict, binary: bytes | None, allowed: dict[str, list[str]], data: bytes, glb: bool, warnings: list[str]
) -> tuple[dict, bytes]:
    """(header, file bytes) for trimesh, with every TRIANGLE_FAN of 3 or more vertices made a
    TRIANGLES primitive over its fanned indices (uint32, in a data: URI buffer appended to the
    copy), so that trimesh reads what the direct reader reads. The file itself is unchanged
    where it has no fan; a fan whose indices cannot be read stays a fan, which trimesh skips
    (with a warning)."""
    fans = [prim for mesh in header.get("meshes", []) for prim in mesh.get("primitives", [])
            if prim.get("mode") == _FAN and fan_vertex_count(header, prim) >= 3]
    if not fans:
        return header, data
    header = json.loads(json.dumps(header))
    unread = 0
    for mesh in header["meshes"]:
        for prim in mesh["primitives"]:
            if prim.get("mode") != _FAN or fan_vertex_count(header, prim) < 3:
                continue
            # compressed (Draco) geometry: the accessors hold no data of their own
            indices = None if prim.get("extensions") else fan_indices(header, binary, allowed, prim)
            if indices is None:
                unread += 1
                continue
            blob = indices.astype("<u4").tobytes()
            header.setdefault("buffers", []).append(
                {"byteLength": len(blob), "uri": "data:application/octet-stream;base64," + base64.b64encode(blob).decode()})
            header.setdefault("bufferViews", []).append({"buffer": len(header["buffers"]) - 1, "byteLength": len(blob)})
            header.setdefault("accessors", []).append(
                {"bufferView": len(header["bufferViews"]) - 1, "componentType": 5125, "count": len(indices),
                 "type": "SCALAR"})
            prim["indices"], prim["mode"] = len(header["accessors"]) - 1, 4
    if unread:
        warnings.append(f"skipped {unread} TRIANGLE_FAN primitive{'s' if unread > 1 else ''} (indices unreadable or compressed)")
    text = json.dumps(header).encode("utf-8")
    if _json_starts_with_bom(data, glb):
        text = b"\xef\xbb\xbf" + text
    if not glb:
        return header, text
    text += b" " * (-len(text) % 4)
    chunks = struct.pack("<II", len(text), GLB_JSON) + text
    if binary is not None:
        chunks += struct.pack("<II", len(binary), GLB_BIN) + binary
    return header, struct.pack("<4sII", GLB_MAGIC, 2, 12 + len(chunks)) + chunks


def gltf_instances(
    path: Path, data: bytes, ext: str, allow_external: bool, warnings: list[str], attributes: bool = False
) -> list[Instance]:
    """One Instance per (node, triangle primitive), sorted by node index then primitive.

    ``attributes``: also read each primitive's UVs, COLOR_0 and material index (``gltf_attrs``),
    the same way whichever path read the geometry."""
    glb = ext == ".glb"
    header, binary = parse_glb(path, data) if glb else (parse_json(path, data), None)
    try:
        allowed, skipped_modes = _check_gltf(path, header, binary, glb, allow_external)
    except SceneError:
        raise
    except ValueError as exc:  # a field out of range, worded by the checks
        raise fail(path, f"malformed glTF: {exc}") from None
    except Exception as exc:  # a field of the wrong type (a number where a list belongs ...)
        raise fail(path, f"malformed glTF ({short_error(exc)})") from None
    for mode, n in skipped_modes.items():
        plural = "s" if n > 1 else ""
        if mode == _SHORT_FAN:
            warnings.append(f"skipped {n} TRIANGLE_FAN primitive{plural} of fewer than 3 vertices (no triangle)")
        else:
            warnings.append(f"skipped {n} {mode} primitive{plural} (only triangles, strips and fans are read)")
    if "EXT_mesh_gpu_instancing" in header.get("extensionsUsed", []):
        warnings.append("EXT_mesh_gpu_instancing ignored: each instanced mesh is placed once, at its node")

    placements = direct_placements(header, binary, allowed, _json_starts_with_bom(data, glb))
    if placements is not None:
        try:
            instances = [_placed_instance(header, placed) for placed in placements]
        except Exception as exc:  # as the trimesh path words it
            raise fail(path, f"malformed glTF ({short_error(exc)})") from None
        if attributes:
            from .gltf_attrs import add_gltf_attributes

            add_gltf_attributes(path, header, binary, allowed, instances, allow_external, warnings)
        return instances

    header, data = _fans_as_triangles(header, binary, allowed, data, glb, warnings)
    # materials come from the JSON, so trimesh need not build them (nor decode any texture)
    tscene = trimesh_scene(path, data, allowed, skip_materials=True)
    try:
        meshes, nodes = header.get("meshes", []), header.get("nodes", [])
        accessors = header.get("accessors", [])
        frames = _gltf_frames(header, tscene.graph.base_frame)
        primitives = _gltf_primitives(header)
        parents = tscene.graph.transforms.parents
        found = []
        for order, (frame, transform, geom_name, geom) in enumerate(mesh_nodes(tscene, warnings)):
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
            found.append((key, Instance(name or str(geom_name), transform, vertices, geom.faces, material,
                                        source=mesh_prim)))
    except SceneError:
        raise
    except Exception as exc:
        raise fail(path, f"malformed glTF ({short_error(exc)})") from None
    found.sort(key=lambda item: item[0])
    instances = [inst for _, inst in found]
    if attributes:  # from the file's own JSON (the fanned copy only adds index accessors)
        from .gltf_attrs import add_gltf_attributes

        add_gltf_attributes(path, header, binary, allowed, instances, allow_external, warnings)
    return instances


def gltf_document(path: Path, data: bytes, allow_external: bool) -> tuple[dict, Any, list[str]]:
    """(header, accessor reader, warnings) of a glTF file after the same checks as
    ``gltf_instances``: for the animated scenes (``rig``), which read more than triangles.
    ``reader(index) -> (values, componentType)`` decodes an accessor (sparse ones included)."""
    from .accessors import accessor_reader

    glb = path.suffix.lower() == ".glb"
    header, binary = parse_glb(path, data) if glb else (parse_json(path, data), None)
    try:
        allowed, _ = _check_gltf(path, header, binary, glb, allow_external)
    except SceneError:
        raise
    except Exception as exc:
        raise fail(path, f"malformed glTF ({short_error(exc)})") from None
    return header, accessor_reader(path, header, binary, allowed), []
