"""The bytes of an ``.exr`` slicemap written band by band (``voxelize.stream``): the header that
``exr.write`` would give the whole slicemap, and ZIP chunks of a few rows at a time compressed by
OpenEXR itself, so that a streamed file is byte for byte the file ``exr.write`` writes."""
from __future__ import annotations

import io
import struct

import numpy as np

from ..io.registry import fail
from ..slicemap import Slicemap
from . import exr

#: Scanlines per ZIP chunk (OpenEXR's constant for ZIP compression).
ZIP_CHUNK_ROWS = exr.ZIP_CHUNK_ROWS


def _attribute(name: str, kind: str, value: bytes) -> bytes:
    return name.encode("ascii") + b"\0" + kind.encode("ascii") + b"\0" + struct.pack("<i", len(value)) + value


def header_bytes(slicemap: Slicemap, where: str) -> bytes:
    """The header bytes ``write`` gives ``slicemap`` (through OpenEXR): magic, version 2, every
    attribute sorted by name, the terminating 0. The offset table follows."""
    grid = slicemap.grid
    types = {name: exr.UINT for name in exr.channel_names(grid.words)}
    if grid.column_range is not None:
        types.update({name: exr.FLOAT for name in exr.RANGE_CHANNELS})
    chlist = b"".join(n.encode("ascii") + b"\0" + struct.pack("<iB3xii", types[n], 0, 1, 1) for n in sorted(types)) + b"\0"
    window = struct.pack("<4i", 0, 0, grid.width - 1, grid.height - 1)
    attributes = {
        "channels": ("chlist", chlist),
        "compression": ("compression", bytes([exr.ZIP_COMPRESSION])),
        "dataWindow": ("box2i", window),
        "displayWindow": ("box2i", window),
        "lineOrder": ("lineOrder", b"\0"),
        "pixelAspectRatio": ("float", struct.pack("<f", 1.0)),
        "screenWindowCenter": ("v2f", struct.pack("<2f", 0.0, 0.0)),
        "screenWindowWidth": ("float", struct.pack("<f", 1.0)),
        "type": ("string", b"scanlineimage"),
    }
    for name, value in exr.header_attributes(slicemap, where).items():
        kind = exr.ATTRIBUTES[name]
        if kind == "int":
            raw = struct.pack("<i", int(value))
        elif kind == "m44d":
            raw = struct.pack("<16d", *np.asarray(value, dtype=np.float64).ravel())
        else:
            raw = str(value).encode("utf-8")
        attributes[name] = (kind, raw)
    body = b"".join(_attribute(name, kind, raw) for name, (kind, raw) in sorted(attributes.items()))
    return exr.MAGIC + struct.pack("<I", 2) + body + b"\0"


def zip_chunks(block: np.ndarray, ranges: np.ndarray | None, where: str) -> list[tuple[int, bytes]]:
    """(first scanline within ``block``, chunk bytes) of the word rows ``block`` (Q, rows, W)
    flipped, as OpenEXR writes them: a small image of those rows (and of a fitted grid's
    ``ranges`` (2, rows, W), the exr.FLOAT channels near and far), its chunks lifted out."""
    OpenEXR = exr.openexr_module(where)
    channels = {exr.channel_name(q): np.ascontiguousarray(block[q, ::-1]) for q in range(block.shape[0])}
    if ranges is not None:
        for plane, name in enumerate(exr.RANGE_CHANNELS):
            channels[name] = np.ascontiguousarray(ranges[plane, ::-1], dtype=np.float32)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    buffer = io.BytesIO()
    try:
        OpenEXR.File(header, channels).write(buffer)
    except Exception as exc:  # noqa: BLE001 - OpenEXR raises RuntimeError/ValueError/TypeError
        raise fail(where, f"OpenEXR could not compress the image ({exc})") from None
    data = buffer.getvalue()
    parsed = exr.parse_header(data, "<chunk>")
    count = -(-block.shape[1] // ZIP_CHUNK_ROWS)
    offsets = struct.unpack_from(f"<{count}Q", data, parsed.end)
    out = []
    for offset in offsets:
        y, size = struct.unpack_from("<ii", data, offset)
        out.append((y, data[offset + 8:offset + 8 + size]))
    out.sort()
    return out
