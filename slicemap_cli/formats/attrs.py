"""The bytes of per-voxel attributes (``voxelize --attributes``), shared by .npy/.u32 and .exr.

One record per set voxel, in voxel order: rows j, then columns i, then slices k ascending, so
column (i, j)'s records start at the number of set voxels of the columns before it in row-major
order (``column_offsets``) and run for its own popcount. Fields (struct of arrays, in this
order; docs/FORMAT.md section 7):

=========  ===========  ==========================================================
offsets    <u8 (H, W)   first record of each column (``.attrs`` file only)
coverage   <u4 (N,)     surface samples averaged into the record (0: none)
color      u1 (N, 4)    sRGB R, G, B, linear alpha (when present)
normal     <f4 (N, 3)   mean unit normal, world space (when present)
material   <u4 (N,)     index into ``materials``; 0xFFFFFFFF: none (when present)
=========  ===========  ==========================================================

Beside ``out.npy`` (or ``.u32``) they are the bare bytes of those arrays, one after another, in
``out.npy.attrs``; the sidecar's ``attributes`` key describes them. In an .exr they are a second
part named ``attributes`` (see ``exr_parts``).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..io.registry import fail
from ..slicemap import NO_MATERIAL, Slicemap, VoxelAttributes, column_offsets, popcount

#: Field -> (dtype, values per record), in file order after ``offsets``.
FIELDS = {"coverage": ("<u4", 1), "color": ("u1", 4), "normal": ("<f4", 3), "material": ("<u4", 1)}
OFFSETS_DTYPE = "<u8"


def attrs_path(path: Path) -> Path:
    """``out.npy`` -> ``out.npy.attrs``."""
    return path.with_name(path.name + ".attrs")


def descriptor(slicemap: Slicemap, data_name: str | None) -> dict[str, Any]:
    """The sidecar's ``attributes`` value (also the EXR part's ``slicemapAttributes`` JSON)."""
    attrs = slicemap.attributes
    assert attrs is not None
    fields = ["coverage", *attrs.names]
    out: dict[str, Any] = {}
    if data_name is not None:
        out["data"] = data_name
        fields = ["offsets", *fields]
    out.update({"count": attrs.count, "fields": fields, "materials": list(attrs.materials)})
    return out


def arrays_of(attrs: VoxelAttributes) -> dict[str, np.ndarray]:
    """Field name -> little-endian array, for the fields present."""
    out = {"coverage": np.ascontiguousarray(attrs.coverage, "<u4")}
    for name in attrs.names:
        dtype, _ = FIELDS[name]
        out[name] = np.ascontiguousarray(getattr(attrs, name), dtype)
    return out


def encode_file(slicemap: Slicemap) -> bytes:
    """The ``.attrs`` file's bytes."""
    assert slicemap.attributes is not None
    parts = [np.ascontiguousarray(column_offsets(slicemap.words), OFFSETS_DTYPE).tobytes()]
    parts += [a.tobytes() for a in arrays_of(slicemap.attributes).values()]
    return b"".join(parts)


def check_descriptor(value: Any, where: str) -> tuple[int, list[str], list[str]]:
    """(count, fields after offsets, materials) of an ``attributes`` descriptor, checked."""
    if not isinstance(value, dict):
        raise fail(where, "'attributes' must be a JSON object")
    count, fields, materials = value.get("count"), value.get("fields"), value.get("materials", [])
    if isinstance(count, bool) or not isinstance(count, int) or count < 0:
        raise fail(where, f"attributes count is {count!r}, expected an integer >= 0")
    if not isinstance(fields, list) or not all(isinstance(f, str) for f in fields):
        raise fail(where, "attributes fields must be a list of names")
    body = [f for f in fields if f != "offsets"]
    unknown = [f for f in body if f not in FIELDS]
    if unknown or "coverage" not in body or len(set(body)) != len(body):
        raise fail(where, f"attributes fields {fields} (known: offsets, {', '.join(FIELDS)}; coverage required)")
    if [f for f in FIELDS if f in body] != body:
        raise fail(where, f"attributes fields {fields} are not in the order {', '.join(FIELDS)}")
    if not isinstance(materials, list) or not all(isinstance(m, str) for m in materials):
        raise fail(where, "attributes materials must be a list of names")
    return count, body, materials


def from_arrays(arrays: dict[str, np.ndarray], count: int, materials: list[str], where: str) -> VoxelAttributes:
    """A VoxelAttributes from decoded field arrays, with the value checks."""
    shaped = {}
    for name, values in arrays.items():
        _, width = FIELDS[name]
        values = np.asarray(values).reshape((count, width) if width > 1 else (count,))
        shaped[name] = values
    material = shaped.get("material")
    if material is not None and len(material):
        bad = (material != NO_MATERIAL) & (material >= len(materials))
        if bad.any():
            raise fail(where, f"attribute material {int(material[bad][0])} names no material ({len(materials)} known)")
    return VoxelAttributes(shaped["coverage"].astype(np.uint32), shaped.get("color"),
                           None if "normal" not in shaped else shaped["normal"].astype(np.float32),
                           None if material is None else material.astype(np.uint32), list(materials))


def decode_file(path: Path, value: Any, words: np.ndarray, where: str) -> VoxelAttributes:
    """Read and check ``<data>.attrs`` against the sidecar's descriptor and the words."""
    count, body, materials = check_descriptor(value, where)
    q, h, w = words.shape
    side = attrs_path(path)
    need = h * w * 8 + sum(count * np.dtype(FIELDS[f][0]).itemsize * FIELDS[f][1] for f in body)
    try:
        data = side.read_bytes()
    except FileNotFoundError:
        raise fail(path, f"attribute file {side.name} is missing (the sidecar says it has attributes)") from None
    except OSError as exc:
        raise fail(side, f"cannot read ({exc.strerror or exc})") from None
    if len(data) != need:
        raise fail(side, f"{len(data)} bytes, the sidecar's {count} records of {', '.join(body)} need {need}")
    offsets = np.frombuffer(data, OFFSETS_DTYPE, count=h * w).reshape(h, w)
    expected = column_offsets(words)
    total = int(popcount(words).sum(dtype=np.int64))
    if count != total or not np.array_equal(offsets, expected):
        raise fail(side, f"attribute records ({count}) and column offsets do not match the {total} set voxels")
    pos, arrays = h * w * 8, {}
    for name in body:
        dtype, width = FIELDS[name]
        arrays[name] = np.frombuffer(data, dtype, count=count * width, offset=pos)
        pos += count * width * np.dtype(dtype).itemsize
    return from_arrays(arrays, count, materials, str(side))
