"""glTF materials, UVs and COLOR_0 for ``voxelize --attributes``, straight from the JSON.

Both glTF geometry paths (``gltf_direct`` and trimesh) hand each Instance its (mesh,
primitive) in ``Instance.source``; this module then reads the primitive's TEXCOORD_n and COLOR_0
accessors with ``gltf_direct``'s accessor reader and builds the ``Material`` list from the JSON.
The attributes therefore never depend on which path read the positions: the same numbers either
way. Nothing here decodes an image (``textures`` does, and only for the colour attribute).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .glb import data_uri_bytes
from .gltf_direct import accessor_values, buffer_views
from .materials import NEAREST, REPEAT, WRAP_MODES, Material, TextureRef, apply_uv_transform, texture_transform
from .messages import quote_uri
from .model import Instance
from .sandbox import uri_paths

#: glTF normalized unsigned integer component types -> divisor (spec 3.11).
_UNSIGNED_DIVISOR = {5121: 255.0, 5123: 65535.0}
DEFAULT_NAME = "default"


def _name(material: dict, index: int) -> str:
    name = material.get("name")
    return name if isinstance(name, str) and name else f"material{index}"


def _factor(material: dict) -> tuple[float, float, float, float]:
    pbr = material.get("pbrMetallicRoughness", {})
    factor = pbr.get("baseColorFactor", [1.0, 1.0, 1.0, 1.0]) if isinstance(pbr, dict) else None
    try:
        return tuple(float(c) for c in np.clip(np.asarray(factor, dtype=np.float64).reshape(4), 0.0, 1.0))
    except (TypeError, ValueError):
        return (1.0, 1.0, 1.0, 1.0)


def _image_loader(path: Path, header: dict, views: list | None, index: int, allow_external: bool):
    """(name, loader) of image ``index``: bytes from its data: URI, file or bufferView."""
    image = header["images"][index]
    uri = image.get("uri")
    if isinstance(uri, str) and uri[:5].lower() == "data:":
        def load() -> bytes:
            return data_uri_bytes(uri)
        return f"image {index} (data: URI)", load
    if isinstance(uri, str):
        paths = uri_paths(uri, os.path.abspath(path.parent), allow_external)  # checked before, by gltf

        def load() -> bytes:
            for candidate in paths:
                if os.path.isfile(candidate):
                    with open(candidate, "rb") as f:
                        return f.read()
            raise FileNotFoundError(f"{quote_uri(uri)} not found")
        return f"image {index} {quote_uri(uri)}", load
    view = image.get("bufferView")

    def load() -> bytes:
        if views is None or not isinstance(view, int) or not 0 <= view < len(views):
            raise ValueError("no bufferView")
        return bytes(views[view])
    return f"image {index} (bufferView {view})", load


def _texture(path: Path, header: dict, views: list | None, info: dict, allow_external: bool) -> TextureRef | None:
    textures = header.get("textures", [])
    index = info.get("index")
    if not isinstance(index, int) or not 0 <= index < len(textures):
        return None
    texture = textures[index]
    source = texture.get("source")
    if not isinstance(source, int) or not 0 <= source < len(header.get("images", [])):
        return None
    samplers = header.get("samplers", [])
    sampler = samplers[texture["sampler"]] if isinstance(texture.get("sampler"), int) and \
        0 <= texture["sampler"] < len(samplers) else {}
    wrap_s, wrap_t = sampler.get("wrapS", REPEAT), sampler.get("wrapT", REPEAT)
    name, load = _image_loader(path, header, views, source, allow_external)
    return TextureRef(name, load, wrap_s if wrap_s in WRAP_MODES else REPEAT, wrap_t if wrap_t in WRAP_MODES else REPEAT,
                      sampler.get("magFilter") == NEAREST, key=f"image{source}")


def gltf_materials(path: Path, header: dict, views: list | None, allow_external: bool) -> list[Material]:
    """The file's materials in order, then the spec's default (white, untextured)."""
    out = []
    for i, material in enumerate(header.get("materials", [])):
        pbr = material.get("pbrMetallicRoughness", {})
        info = pbr.get("baseColorTexture") if isinstance(pbr, dict) else None
        texture = _texture(path, header, views, info, allow_external) if isinstance(info, dict) else None
        out.append(Material(_name(material, i), _factor(material), texture))
    names = {m.name for m in out}
    default = DEFAULT_NAME if DEFAULT_NAME not in names else f"{DEFAULT_NAME}#{len(out)}"
    out.append(Material(default, (1.0, 1.0, 1.0, 1.0), None))
    return out


def _float_values(header: dict, views: list, index: int) -> np.ndarray:
    acc = header["accessors"][index]
    values = np.asarray(accessor_values(header, views, index), dtype=np.float64)
    divisor = _UNSIGNED_DIVISOR.get(acc.get("componentType"))
    if divisor is not None:  # TEXCOORD / COLOR_0 integers are normalized (spec 3.7.2.1)
        values = values / divisor
    return values.reshape(len(values), -1)


def _tex_coord_set(material: dict) -> tuple[int, np.ndarray | None]:
    pbr = material.get("pbrMetallicRoughness", {})
    info = pbr.get("baseColorTexture") if isinstance(pbr, dict) else None
    if not isinstance(info, dict):
        return 0, None
    matrix, override = texture_transform(info)
    tex_coord = info.get("texCoord", 0)
    if override is not None:
        tex_coord = override
    return tex_coord if isinstance(tex_coord, int) else 0, matrix


def add_gltf_attributes(path: Path, header: dict, binary: bytes | None, allowed: dict[str, list[str]],
                        instances: list[Instance], allow_external: bool, warnings: list[str]) -> None:
    """Fill each Instance's ``uv``, ``color`` and ``surface_material``: (index, the file's list)."""
    try:
        views = buffer_views(header, binary, allowed)
    except Exception:  # noqa: BLE001 - a buffer the geometry path did not need
        views = None
    materials = gltf_materials(path, header, views, allow_external)
    default = len(materials) - 1
    for inst in instances:
        inst.surface_material = (default, materials)
        if not isinstance(inst.source, tuple) or views is None:
            continue
        mesh, prim_index = inst.source
        prim = header["meshes"][mesh]["primitives"][prim_index]
        attributes = prim.get("attributes", {})
        count = len(inst.vertices)
        material = prim.get("material")
        if isinstance(material, int):
            inst.surface_material = (material, materials)
            tex_coord, matrix = _tex_coord_set(header["materials"][material])
            key = f"TEXCOORD_{tex_coord}"
            if materials[material].texture is not None:
                inst.uv = _read(header, views, attributes.get(key), count, 2, path, key, warnings)
                if inst.uv is not None:
                    inst.uv = apply_uv_transform(inst.uv, matrix)
                else:
                    warnings.append(f"mesh {mesh} primitive {prim_index} has no usable {key}: its texture is not applied")
        if "COLOR_0" in attributes:
            color = _read(header, views, attributes["COLOR_0"], count, None, path, "COLOR_0", warnings)
            if color is not None and color.shape[1] == 3:
                color = np.hstack([color, np.ones((len(color), 1))])
            if color is not None and color.shape[1] == 4:
                inst.color = np.clip(color, 0.0, 1.0)


def _read(header: dict, views: list, index: object, count: int, width: int | None, path: Path, what: str,
          warnings: list[str]) -> np.ndarray | None:
    """A per-vertex float accessor (V, width), or None with a warning when it does not fit."""
    if not isinstance(index, int) or not 0 <= index < len(header.get("accessors", [])):
        return None
    acc = header["accessors"][index]
    try:
        if "sparse" in acc:
            raise ValueError("sparse accessors are not read for attributes")
        values = _float_values(header, views, index)
    except Exception as exc:  # noqa: BLE001 - an accessor only the attributes use
        warnings.append(f"{what} accessor {index} unreadable ({type(exc).__name__}); ignored")
        return None
    if len(values) != count or (width is not None and values.shape[1] != width) or not np.isfinite(values).all():
        warnings.append(f"{what} accessor {index} does not match its mesh ({values.shape} for {count} vertices); ignored")
        return None
    return values
