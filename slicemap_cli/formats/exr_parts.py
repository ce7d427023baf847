"""Slicemap EXRs with per-voxel attributes: a two-part OpenEXR file (docs/FORMAT.md, section 7).

Part 0, named ``slicemap``, is the slicemap image exactly as a single-part file has it (same
channels, same ``slicemap*`` attributes). Part 1, named ``attributes``, is a scanline image of
the records: record r at pixel (x = r % A, y = r // A), A = min(N, ``RECORD_ROW``) records per
row (no flip), the last row padded with zeros. Its channels: ``coverage`` (UINT), ``color``
(UINT: the four bytes R, G, B, A as one little-endian word, R lowest), ``normal.x``,
``normal.y``, ``normal.z`` (FLOAT) and ``material`` (UINT), those present; its attribute
``slicemapAttributes`` is the JSON descriptor (count, fields, materials). OpenEXR requires the
parts to share ``displayWindow``: part 1's is part 0's, its ``dataWindow`` is (0, 0)-(A-1, rows-1).

Files without attributes stay single-part (``exr``), byte for byte as before. Headers are parsed
here (every size checked before a pixel is decoded); the pixels are decoded by OpenEXR.
"""
from __future__ import annotations

import io
import json
import struct
from typing import Any, BinaryIO

import numpy as np

from ..io.registry import fail
from ..slicemap import Slicemap, popcount
from .attrs import FIELDS, arrays_of, check_descriptor, descriptor, from_arrays

PART_NAMES = ("slicemap", "attributes")
#: Records per row of the attribute part.
RECORD_ROW = 1024
_CHANNELS = {"coverage": ["coverage"], "color": ["color"], "normal": ["normal.x", "normal.y", "normal.z"],
             "material": ["material"]}


def write_parts(OpenEXR: Any, header: dict[str, Any], channels: dict[str, np.ndarray], slicemap: Slicemap,
                fp: BinaryIO) -> None:
    """Write the two-part file: ``header``/``channels`` are part 0's, as ``exr.encode`` made them."""
    attrs = slicemap.attributes
    assert attrs is not None
    n = attrs.count
    row = max(1, min(n, RECORD_ROW))
    rows = max(1, -(-n // row))
    grid = slicemap.grid
    window = (np.array([0, 0], np.int32), np.array([grid.width - 1, grid.height - 1], np.int32))
    part1_header = {
        "compression": header["compression"], "type": OpenEXR.scanlineimage, "displayWindow": window,
        "dataWindow": (np.array([0, 0], np.int32), np.array([row - 1, rows - 1], np.int32)),
        "slicemapAttributes": json.dumps(descriptor(slicemap, None), ensure_ascii=True, separators=(",", ":")),
    }
    planes: dict[str, np.ndarray] = {}
    for name, values in arrays_of(attrs).items():
        if name == "color":
            values = np.ascontiguousarray(values).view("<u4").reshape(n)
        values = values.reshape(n, -1)
        for c, channel in enumerate(_CHANNELS[name]):
            plane = np.zeros(row * rows, np.float32 if name == "normal" else np.uint32)
            plane[:n] = values[:, c]
            planes[channel] = plane.reshape(rows, row)
    parts = [OpenEXR.Part(header, channels, name=PART_NAMES[0]), OpenEXR.Part(part1_header, planes, name=PART_NAMES[1])]
    OpenEXR.File(parts).write(fp)


def parse_headers(buf: bytes, where: str) -> list[Any]:
    """Every part's ``ExrHeader`` of a multi-part file (``exr._Short`` when ``buf`` ends early)."""
    from .exr import _LONG_NAMES, ExrHeader, _Short, read_attributes

    flags = struct.unpack_from("<I", buf, 4)[0] & ~0xFF
    limit = 255 if flags & _LONG_NAMES else 31
    headers, pos = [], 8
    while True:
        if pos >= len(buf):
            raise _Short()
        if buf[pos] == 0:  # the empty header that ends the list
            break
        header = ExrHeader(flags=flags)
        pos = read_attributes(buf, pos, limit, where, header)
        for name, kind in (("channels", "chlist"), ("compression", "compression"), ("dataWindow", "box2i")):
            if header.attributes.get(name, ("",))[0] != kind:
                raise fail(where, f"malformed EXR header (part {len(headers)} has no {name} of type {kind})")
        header.channels = header.value("channels")
        headers.append(header)
        if len(headers) > len(PART_NAMES):
            break
    names = [h.attributes.get("name", ("", b""))[1] for h in headers]
    if [n.decode("ascii", "replace") if isinstance(n, bytes) else n for n in names] != list(PART_NAMES):
        raise fail(where, f"a multi-part slicemap EXR has exactly the parts {', '.join(PART_NAMES)} (found {len(headers)})")
    headers[0].end = pos + 1
    return headers


def _descriptor(header: Any, md: dict[str, Any], where: str) -> tuple[int, list[str], list[str]]:
    from .exr import FLOAT, UINT

    if header.attributes.get("slicemapAttributes", ("",))[0] != "string":
        raise fail(where, "the attributes part has no slicemapAttributes string")
    try:
        value = json.loads(header.value("slicemapAttributes").decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise fail(where, "slicemapAttributes is not valid JSON") from None
    count, body, materials = check_descriptor(value, where)
    expected = {c: (FLOAT if f == "normal" else UINT) for f in body for c in _CHANNELS[f]}
    present = {name: kind for name, kind, _, _ in header.channels}
    if present != expected:
        raise fail(where, f"the attributes part has channels {sorted(present)}, its fields need {sorted(expected)}")
    x0, y0, x1, y1 = header.value("dataWindow")
    row, rows = x1 - x0 + 1, y1 - y0 + 1
    if (x0, y0) != (0, 0) or row < 1 or rows < 1 or row * rows < count or row * (rows - 1) >= max(count, 1):
        raise fail(where, f"the attributes part's data window ({row} x {rows}) does not hold {count} records in rows")
    return count, body, materials


def decode(buf: bytes, where: str) -> Slicemap:
    """A slicemap with attributes from the complete bytes of a two-part EXR."""
    from .base import check_metadata, fitted_grid, slicemap_of
    from .exr import _DEFLATE_MAX_RATIO, _decodeopenexr_module, _split, _check_image, metadata_from_header, openexr_module
    from .exr import _Short

    try:
        headers = parse_headers(buf, where)
    except _Short:
        raise fail(where, "truncated: the file ends inside the EXR headers") from None
    md = metadata_from_header(headers[0], where)
    grid = check_metadata(md, where)
    names = _check_image(headers[0], md, where)
    count, body, materials = _descriptor(headers[1], md, where)
    claimed = (len(names) * md["width"] * md["height"] + len(headers[1].channels) * max(count, 1)) * 4
    if claimed > len(buf) * _DEFLATE_MAX_RATIO + 4096:
        raise fail(where, f"damaged: {len(buf)} bytes cannot hold the {claimed} bytes of pixels the headers claim")
    words, column_range = _split(_decodeopenexr_module(buf, names, md, where), names)
    if column_range is not None:
        grid = fitted_grid(grid, column_range, where)
    slicemap = slicemap_of(md, grid, words, where)
    total = int(popcount(slicemap.words).sum(dtype=np.int64))
    if total != count:
        raise fail(where, f"the attributes part holds {count} records for {total} set voxels")
    OpenEXR = openexr_module(where)
    try:
        part = OpenEXR.File(io.BytesIO(buf), separate_channels=True).parts[1]
        planes = {name: np.asarray(part.channels[name].pixels).reshape(-1)[:count] for name in part.channels}
    except Exception as exc:  # noqa: BLE001 - OpenEXR's own errors
        raise fail(where, f"OpenEXR could not decode the attributes part ({exc})") from None
    arrays = {}
    for field in body:
        columns = [planes[c] for c in _CHANNELS[field]]
        if field == "color":
            arrays[field] = np.ascontiguousarray(columns[0], "<u4").view(np.uint8).reshape(count, 4)
        else:
            arrays[field] = np.stack(columns, axis=1).astype(FIELDS[field][0]) if len(columns) > 1 else columns[0]
    slicemap.attributes = from_arrays(arrays, count, materials, where)
    return slicemap


def read_metadata(buf: bytes, where: str) -> dict[str, Any]:
    """The metadata of a two-part file from its headers (plus ``attributes``: the descriptor)."""
    from .base import check_metadata
    from .exr import _check_image, metadata_from_header

    headers = parse_headers(buf, where)
    md = metadata_from_header(headers[0], where)
    check_metadata(md, where)
    _check_image(headers[0], md, where)
    count, body, materials = _descriptor(headers[1], md, where)
    md["attributes"] = {"count": count, "fields": body, "materials": materials}
    return md
