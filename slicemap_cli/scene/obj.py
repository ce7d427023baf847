"""OBJ scenes and their .mtl materials.

``obj_instances`` reads the ``mtllib`` files the sandbox allows (the first one, as trimesh does,
plus any others declared), parses the few .mtl lines that matter (``Kd``, ``d``, ``Tr``) itself,
and splits the geometry by object, group and material: one ``Instance`` per piece, in file
order. ``obj_direct`` reads the common files straight into numpy, piece for piece what trimesh
gives; whatever it declines goes through trimesh (``_trimesh_pieces``).
"""
from __future__ import annotations

import os
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from ..errors import SceneError
from .messages import fail, quote_uri, short_error
from . import obj_direct
from .model import DEFAULT_MATERIAL, Instance
from .sandbox import mesh_nodes, trimesh_scene, uri_paths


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
            elif key == "map_kd":
                current["map_Kd"] = parts[-1]  # options (-s, -o ...) come before the file name
        except ValueError:
            continue  # a malformed number: keep the defaults, as renderers do
    return materials


def _obj_material(entry: dict | None, fallback: object) -> tuple:
    """(base_color, opacity, alpha_mode) from a parsed .mtl entry (or trimesh's material)."""
    if entry is None:
        if fallback is None:
            return DEFAULT_MATERIAL
        # only trimesh knew this material: its uint8 diffuse and raw kwargs
        rgb = tuple(_normalise_color(getattr(fallback, "diffuse", None))[:3])
        entry = {"Kd": rgb}
        d = getattr(fallback, "kwargs", {}).get("d")
        try:
            entry["d"] = float(d[0] if isinstance(d, (list, tuple)) else d)
        except (TypeError, ValueError, IndexError):
            pass
    rgb = entry.get("Kd", DEFAULT_MATERIAL[0][:3])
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
        return DEFAULT_MATERIAL[0]
    arr = np.asarray(value).reshape(-1)
    if arr.dtype.kind in "ui":
        arr = arr.astype(np.float64) / 255.0
    arr = np.clip(arr.astype(np.float64), 0.0, 1.0)
    if len(arr) == 3:
        arr = np.append(arr, 1.0)
    return tuple(float(c) for c in arr[:4])


def _lines_with(text: str, word: str) -> str:
    """The lines of ``text`` that contain ``word``, joined by newlines: what a line-anchored
    regex for it matches, without scanning every line of a large file (re's ``^`` is slow)."""
    lines, pos = [], text.find(word)
    while pos >= 0:
        end = text.find("\n", pos)
        end = len(text) if end < 0 else end
        lines.append(text[text.rfind("\n", 0, pos) + 1 : end])
        pos = text.find(word, end)
    return "\n".join(lines)


def obj_instances(path: Path, data: bytes, allow_external: bool, warnings: list[str],
                  attributes: bool = False) -> list[Instance]:
    """One Instance per (object, group, material) piece trimesh splits the OBJ into, file order.

    ``attributes``: also give each its UVs (``vt``, flipped to glTF's top-left origin) and its
    ``Material`` (``Kd``, ``d``, ``map_Kd`` resolved beside the .mtl by the sandbox rules)."""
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
    libraries = re.findall(r"^[ \t]*mtllib[ \t]+(.+?)[ \t]*$", _lines_with(text, "mtllib"), flags=re.M)
    declared = set(libraries)  # real mtllib lines: the only ones worth a warning
    if first_name and first_name not in declared:
        libraries.insert(0, first_name)
    usemtl = set(re.findall(r"^[ \t]*usemtl[ \t]+(.+?)[ \t]*$", _lines_with(text, "usemtl"), flags=re.M))

    allowed: dict[str, list[str]] = {}
    mtl: dict[str, dict] = {}
    first_count, first_data = 0, b""  # trimesh reads the first library only: its names count
    for lib in libraries:
        try:
            paths = uri_paths(lib, folder, allow_external)
        except ValueError as exc:
            if lib in declared:
                warnings.append(f"material library {quote_uri(lib)} ignored: it {exc}")
            continue
        found = [p for p in paths if os.path.isfile(p)]
        if not found:
            if lib in declared:
                warnings.append(f"material library {quote_uri(lib)} not found; default materials used")
            continue
        try:
            with open(found[0], "rb") as f:
                raw = f.read()
            parsed = _parse_mtl(raw.decode("utf-8", errors="replace"))
        except OSError as exc:
            warnings.append(f"material library {quote_uri(lib)} unreadable ({exc.strerror or exc})")
            continue
        allowed[lib] = paths
        for name, entry in parsed.items():
            entry["_folder"] = os.path.dirname(found[0])
            mtl.setdefault(name, entry)
        if lib == first_name:
            first_count, first_data = len(parsed), raw

    walked = _direct_pieces(text, path, first_data, mtl)
    if walked is None:
        walked = _trimesh_pieces(path, text, allowed, warnings)
    try:
        instances = []
        for geom_name, transform, vertices, faces, mname, material, uv in walked:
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
            inst = Instance(name, transform, vertices, faces,
                            _obj_material(entry, material if (mname and entry is None) else None))
            if attributes:
                _add_obj_attributes(inst, uv, mname, entry, folder, allow_external, warnings)
            instances.append(inst)
    except SceneError:
        raise
    except Exception as exc:
        raise fail(path, f"malformed OBJ ({short_error(exc)})") from None
    return instances


def _add_obj_attributes(inst: Instance, uv: object, mname: str | None, entry: dict | None, folder: str,
                        allow_external: bool, warnings: list[str]) -> None:
    """UVs and the Material of one OBJ piece (``voxelize --attributes``)."""
    from .materials import Material, TextureRef

    inst.source = mname
    if uv is not None and len(uv) == len(inst.vertices):
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        inst.uv = np.stack([uv[:, 0], 1.0 - uv[:, 1]], axis=1)  # OBJ's v points up the image
    if mname is None:
        return
    color, _opacity, _mode = inst.material
    texture = None
    image = entry.get("map_Kd") if entry else None
    if image:
        try:
            paths = uri_paths(image, entry.get("_folder", folder), allow_external)
        except ValueError as exc:
            warnings.append(f"texture {quote_uri(image)} of material '{mname}' ignored: it {exc}")
            paths = []

        def load(paths: list[str] = paths, image: str = image) -> bytes:
            for candidate in paths:
                if os.path.isfile(candidate):
                    with open(candidate, "rb") as f:
                        return f.read()
            raise FileNotFoundError(f"{quote_uri(image)} not found")

        if paths:
            texture = TextureRef(f"map_Kd {quote_uri(image)}", load, key=paths[0])
    inst.surface_material = Material(mname, tuple(color), texture)


def _direct_pieces(text: str, path: Path, first_data: bytes, mtl: dict) -> list | None:
    """The pieces from ``obj_direct`` (no trimesh), as ``_trimesh_pieces`` lists them; None when
    the reader declines or trimesh would know a material that our .mtl parse does not.
    ``first_data``: the bytes of the first ``mtllib`` (b"" when it was not read), which is the
    file trimesh's resolver serves it."""
    if not obj_direct.ENABLED:
        return None
    names = obj_direct.trimesh_material_names(first_data) if first_data else set()
    if names is None:
        return None
    pieces = obj_direct.read_pieces(text, path.name, names)
    if pieces is None or any(p.material not in (None, obj_direct.UNTITLED) and p.material not in mtl
                             for p in pieces):
        return None
    # trimesh's empty material, as _obj_material reads it when the .mtl does not name it
    untitled = SimpleNamespace(diffuse=np.array(obj_direct.UNTITLED_DIFFUSE, dtype=np.uint8), kwargs={})
    eye = np.eye(4)
    return [(p.name, eye, p.vertices, p.faces, p.material,
             untitled if p.material == obj_direct.UNTITLED else None, p.uv) for p in pieces]


def _trimesh_pieces(path: Path, text: str, allowed: dict, warnings: list[str]) -> list:
    """(name, transform, vertices, faces, material name, trimesh material, uv) per piece that
    trimesh splits the OBJ into (by 'o', 'g' and material), file order."""
    # hand trimesh the text as UTF-8: it chokes on other encodings (latin-1 comments are common)
    tscene = trimesh_scene(
        path, text.encode("utf-8"), allowed, split_objects=True, split_groups=True, group_material=True
    )
    try:
        walked = []
        # trimesh builds OBJ geometry by popping chunks off the end: reversed is file order
        for frame, transform, geom_name, geom in reversed(mesh_nodes(tscene, warnings)):
            visual = getattr(geom, "visual", None)
            material = getattr(visual, "material", None)
            mname = getattr(material, "name", None) if material is not None else None
            walked.append((geom_name, transform, geom.vertices, geom.faces, mname, material,
                           getattr(visual, "uv", None)))
    except SceneError:
        raise
    except Exception as exc:
        raise fail(path, f"malformed OBJ ({short_error(exc)})") from None
    return walked
