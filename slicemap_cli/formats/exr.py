"""``.exr``: OpenEXR scanline image, ZIP compression, one 32-bit UINT channel per word.

Word q of every column is channel ``s{q//4:03d}.{"RGBA"[q%4]}``: layers of four words, so layer
``s000`` holds slices 0..127 as R (0..31), G (32..63), B (64..95), A (96..127). Grid row j is
image row H-1-j (EXR's y points down; this keeps v pointing up in a viewer). The grid, mode and
provenance are header attributes named ``slicemap*``. A fitted grid adds two FLOAT channels,
``near`` and ``far`` (its column ranges, rows flipped like the words), and the attribute
``slicemapFitted`` (int 1). See docs/FORMAT.md for every byte.

Writing goes through the OpenEXR python package (imported on first use). Reading parses the
header here and decodes NONE/ZIPS/ZIP chunks with zlib and numpy, so that every check happens
before anything big is allocated and so that a damaged file gives a ``FormatError`` rather than
OpenEXR's own messages (it prints some to stdout). Files with any other compression (a third-party
tool may recompress) are decoded by OpenEXR after the same header checks.
"""
from __future__ import annotations

import io
import json
import os
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from ..grid import WORD_BITS
from ..io.atomic import write_atomically
from ..io.registry import fail, read_failure
from ..slicemap import Slicemap
from .base import (
    FORMAT_VERSION,
    RANGE_DTYPE,
    RANGE_ORDER,
    Format,
    check_metadata,
    dumps,
    fitted_grid,
    metadata_of,
    slicemap_of,
)

MAGIC = b"\x76\x2f\x31\x01"  # 20000630 as a little-endian int32

#: Words per layer and their channel suffixes, in word order.
LAYER_CHANNELS = "RGBA"

#: EXR pixel type codes (chlist) and names for messages.
UINT, HALF, FLOAT = 0, 1, 2
_PIXEL_TYPE_NAMES = {UINT: "UINT", HALF: "HALF", FLOAT: "FLOAT"}

#: Compression codes: name and scanlines per chunk (from the OpenEXR file layout spec).
_COMPRESSIONS = {
    0: ("none", 1), 1: ("rle", 1), 2: ("zips", 1), 3: ("zip", 16), 4: ("piz", 32),
    5: ("pxr24", 16), 6: ("b44", 32), 7: ("b44a", 32), 8: ("dwaa", 32), 9: ("dwab", 256),
}
NO_COMPRESSION, ZIPS_COMPRESSION, ZIP_COMPRESSION = 0, 2, 3
#: Scanlines per ZIP chunk (OpenEXR's constant for ZIP compression).
ZIP_CHUNK_ROWS = _COMPRESSIONS[ZIP_COMPRESSION][1]
_NATIVE = (NO_COMPRESSION, ZIPS_COMPRESSION, ZIP_COMPRESSION)

#: Deflate emits at least 2 bits per 258-byte match, so no zlib chunk expands more than this.
_DEFLATE_MAX_RATIO = 1032

# version-field flags
_TILED, _LONG_NAMES, _NON_IMAGE, _MULTIPART = 0x200, 0x400, 0x800, 0x1000

#: The header attributes a slicemap EXR carries, with their EXR types.
ATTRIBUTES = {
    "slicemapVersion": "int",
    "slicemapWidth": "int",
    "slicemapHeight": "int",
    "slicemapSlices": "int",
    "slicemapMode": "string",
    "slicemapView": "string",
    "slicemapGridToWorld": "m44d",
    "slicemapWorldToGrid": "m44d",
    "slicemapSliceMapping": "string",
    "slicemapSource": "string",
    "slicemapSourceSha256": "string",
    "slicemapToolVersion": "string",
    "slicemapMeta": "string",
    "slicemapFitted": "int",
}
_OPTIONAL = (
    "slicemapSliceMapping", "slicemapSource", "slicemapSourceSha256", "slicemapToolVersion", "slicemapMeta",
    "slicemapFitted", "slicemapWorldToGrid",
)

#: A fitted grid's FLOAT channels: near and far of every column (base slice coordinates).
RANGE_CHANNELS = ("near", "far")


def channel_name(q: int) -> str:
    """Channel of word q: 0 -> 's000.R', 1 -> 's000.G', 4 -> 's001.R'."""
    return f"s{q // 4:03d}.{LAYER_CHANNELS[q % 4]}"


def channel_names(words: int) -> list[str]:
    """Channels of a column of ``words`` words, in word order."""
    return [channel_name(q) for q in range(words)]


def probe(head: bytes) -> bool:
    """True for bytes that start with the OpenEXR magic number."""
    return head.startswith(MAGIC)


# -- writing ---------------------------------------------------------------------------------


def openexr_module(where: str) -> Any:
    try:
        import OpenEXR
    except ImportError:
        raise fail(where, "writing .exr needs the OpenEXR python package (pip install 'OpenEXR>=3.3')") from None
    return OpenEXR


def header_attributes(slicemap: Slicemap, where: str) -> dict[str, Any]:
    """The ``slicemap*`` attributes, as python values for the OpenEXR package."""
    md = metadata_of(slicemap, where)
    attributes: dict[str, Any] = {
        "slicemapVersion": FORMAT_VERSION,
        "slicemapWidth": md["width"],
        "slicemapHeight": md["height"],
        "slicemapSlices": md["slices"],
        "slicemapMode": md["mode"],
        "slicemapView": dumps(md["view"]),
        "slicemapGridToWorld": np.array(md["grid_to_world"], dtype=np.float64),
        "slicemapWorldToGrid": np.array(md["world_to_grid"], dtype=np.float64),
        "slicemapSliceMapping": md["slice_mapping"],
        "slicemapToolVersion": md["tool_version"],
        "slicemapMeta": dumps(md["meta"]),
    }
    if "column_range" in md:
        attributes["slicemapFitted"] = 1
    if md["source"] is not None:
        attributes["slicemapSource"] = md["source"]
    if md["source_sha256"] is not None:
        attributes["slicemapSourceSha256"] = md["source_sha256"]
    return attributes


def encode(slicemap: Slicemap, fp: BinaryIO, where: str) -> None:
    """Write the EXR bytes of ``slicemap`` to a seekable binary file object."""
    OpenEXR = openexr_module(where)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    header.update(header_attributes(slicemap, where))
    # Image row r is grid row H-1-r. OpenEXR.File replaces the dict's arrays with Channel
    # objects, so the dict is built fresh here and never reused.
    words = slicemap.words
    channels = {channel_name(q): np.ascontiguousarray(words[q, ::-1], dtype=np.uint32) for q in range(words.shape[0])}
    column_range = slicemap.grid.column_range
    if column_range is not None:
        for plane, name in enumerate(RANGE_CHANNELS):
            channels[name] = np.ascontiguousarray(column_range[plane, ::-1], dtype=np.float32)
    try:
        if slicemap.attributes is not None:  # a second part holds them (exr_parts)
            from .exr_parts import write_parts

            write_parts(OpenEXR, header, channels, slicemap, fp)
        else:
            OpenEXR.File(header, channels).write(fp)
    except Exception as exc:  # noqa: BLE001 - OpenEXR raises RuntimeError/ValueError/TypeError
        raise fail(where, f"OpenEXR could not write the image ({exc})") from None


def write(slicemap: Slicemap, path: Path) -> Path:
    """Write ``path`` atomically."""
    path = Path(path)
    return write_atomically(path, lambda fp: encode(slicemap, fp, str(path)))


def write_bytes(slicemap: Slicemap) -> bytes:
    """The whole file in memory (for stdout: OpenEXR seeks back to fill its offset table)."""
    buffer = io.BytesIO()
    encode(slicemap, buffer, "<stdout>")
    return buffer.getvalue()


# -- header parsing --------------------------------------------------------------------------


class _Short(Exception):
    """The buffer ended inside the header: read more, or the file is truncated."""


class _MultiPart(Exception):
    """A multi-part file: a slicemap with attributes is one (``exr_parts``), nothing else is."""


@dataclass
class ExrHeader:
    """What the reader needs from an EXR header, parsed from bytes without OpenEXR."""

    flags: int
    attributes: dict[str, tuple[str, Any]] = field(default_factory=dict)  # name -> (type, value)
    channels: list[tuple[str, int, int, int]] = field(default_factory=list)  # name, type, xs, ys
    end: int = 0  # byte offset just past the header (start of the offset table)

    def value(self, name: str) -> Any:
        return self.attributes[name][1]


def _cstring(buf: bytes, pos: int, limit: int, where: str) -> tuple[str, int]:
    end = buf.find(b"\0", pos, pos + limit + 1)
    if end < 0:
        if len(buf) - pos <= limit:
            raise _Short()
        raise fail(where, f"malformed EXR header (a name longer than {limit} bytes at offset {pos})")
    try:
        return buf[pos:end].decode("ascii"), end + 1
    except UnicodeDecodeError:
        raise fail(where, f"malformed EXR header (non-ASCII name at offset {pos})") from None


def _chlist(data: bytes, where: str) -> list[tuple[str, int, int, int]]:
    out = []
    pos = 0
    while True:
        if pos >= len(data):
            raise fail(where, "malformed EXR header (unterminated channel list)")
        if data[pos] == 0:
            return out
        end = data.find(b"\0", pos)
        if end < 0:
            raise fail(where, "malformed EXR header (unterminated channel name)")
        name = data[pos:end].decode("ascii", errors="replace")
        pos = end + 1
        if pos + 16 > len(data):
            raise fail(where, "malformed EXR header (channel list entry cut short)")
        pixel_type, _linear, xs, ys = struct.unpack_from("<iB3xii", data, pos)
        out.append((name, pixel_type, xs, ys))
        pos += 16


def _decode_attribute(kind: str, data: bytes, name: str, where: str) -> Any:
    sizes = {"int": 4, "float": 4, "double": 8, "m44d": 128, "m44f": 64, "box2i": 16, "compression": 1, "lineOrder": 1}
    if kind in sizes and len(data) != sizes[kind]:
        raise fail(where, f"malformed EXR header (attribute {name} of type {kind} has {len(data)} bytes)")
    if kind == "int":
        return struct.unpack("<i", data)[0]
    if kind == "float":
        return struct.unpack("<f", data)[0]
    if kind == "double":
        return struct.unpack("<d", data)[0]
    if kind == "m44d":
        return np.array(struct.unpack("<16d", data), dtype=np.float64).reshape(4, 4)
    if kind == "box2i":
        return struct.unpack("<4i", data)
    if kind in ("compression", "lineOrder"):
        return data[0]
    if kind == "string":
        return data  # decoded where used: only slicemap strings must be UTF-8
    if kind == "chlist":
        return _chlist(data, where)
    return data


def parse_header(buf: bytes, where: str) -> ExrHeader:
    """Parse magic, version and attributes from the start of ``buf``; raises ``_Short``."""
    if len(buf) < 8:
        if not MAGIC.startswith(buf[:4]):
            raise fail(where, "not an OpenEXR file (bad magic number)")
        raise _Short()
    if buf[:4] != MAGIC:
        raise fail(where, "not an OpenEXR file (bad magic number)")
    version, = struct.unpack_from("<I", buf, 4)
    if version & 0xFF != 2:
        raise fail(where, f"unsupported OpenEXR file version {version & 0xFF}")
    flags = version & ~0xFF
    if flags & _MULTIPART:
        raise _MultiPart()
    if flags & _NON_IMAGE:
        raise fail(where, "deep EXR files are not slicemaps")
    if flags & _TILED:
        raise fail(where, "tiled EXR files are not supported (slicemap EXRs are scanline images)")
    limit = 255 if flags & _LONG_NAMES else 31
    header = ExrHeader(flags=flags)
    header.end = read_attributes(buf, 8, limit, where, header)
    for name, kind in (("channels", "chlist"), ("compression", "compression"), ("dataWindow", "box2i")):
        if header.attributes.get(name, ("",))[0] != kind:
            raise fail(where, f"malformed EXR header (no {name} attribute of type {kind})")
    header.channels = header.value("channels")
    return header


def read_attributes(buf: bytes, pos: int, limit: int, where: Any, header: ExrHeader) -> int:
    """A header's attributes from ``pos`` into ``header.attributes``, up to the zero byte that
    ends them; the position after it (``_Short`` when ``buf`` ends first). ``limit``: the longest
    name the file's flags allow. Multi-part files (``exr_parts``) read each part's with it."""
    while True:
        if pos >= len(buf):
            raise _Short()
        if buf[pos] == 0:
            return pos + 1
        name, pos = _cstring(buf, pos, limit, where)
        kind, pos = _cstring(buf, pos, limit, where)
        if pos + 4 > len(buf):
            raise _Short()
        size, = struct.unpack_from("<i", buf, pos)
        pos += 4
        if size < 0:
            raise fail(where, f"malformed EXR header (attribute {name} has size {size})")
        if pos + size > len(buf):
            raise _Short()
        header.attributes[name] = (kind, _decode_attribute(kind, buf[pos:pos + size], name, where))
        pos += size


def _header_from_file(path: Path) -> tuple[ExrHeader, BinaryIO]:
    """Parse the header of a file, reading only as much as it takes; returns the open file."""
    if os.path.isdir(path):
        raise fail(path, "is a folder, not a slicemap file")
    try:
        fp = open(path, "rb")
    except OSError as exc:
        raise read_failure(path, exc) from None
    try:
        buf = b""
        chunk = 1 << 16
        while True:
            more = fp.read(chunk)
            buf += more
            try:
                return parse_header(buf, str(path)), fp
            except _Short:
                if not more:
                    raise fail(path, "truncated: the file ends inside the EXR header") from None
                chunk *= 2
    except BaseException:
        fp.close()
        raise


def _text(header: ExrHeader, name: str, where: str) -> str:
    try:
        return header.value(name).decode("utf-8")
    except UnicodeDecodeError:
        raise fail(where, f"attribute {name} is not UTF-8 text") from None


def _json_object(header: ExrHeader, name: str, where: str) -> dict[str, Any]:
    try:
        value = json.loads(_text(header, name, where))
    except json.JSONDecodeError as exc:
        raise fail(where, f"attribute {name} is not valid JSON ({exc.msg})") from None
    if not isinstance(value, dict):
        raise fail(where, f"attribute {name} must hold a JSON object")
    return value


def metadata_from_header(header: ExrHeader, where: str) -> dict[str, Any]:
    """The sidecar-schema metadata dict of a slicemap EXR header (validated types)."""
    attrs = header.attributes
    if "slicemapVersion" not in attrs:
        raise fail(where, "not a slicemap EXR: no slicemapVersion attribute")
    for name, kind in ATTRIBUTES.items():
        if name not in attrs:
            if name in _OPTIONAL:
                continue
            raise fail(where, f"slicemap EXR without its {name} attribute")
        if attrs[name][0] != kind:
            raise fail(where, f"attribute {name} has type {attrs[name][0]}, expected {kind}")
    version = header.value("slicemapVersion")
    if version != FORMAT_VERSION:
        raise fail(where, f"unsupported slicemap version {version} (this reader knows {FORMAT_VERSION})")
    optional = {name: _text(header, name, where) if name in attrs else None
                for name in _OPTIONAL if ATTRIBUTES[name] == "string"}
    fitted = "slicemapFitted" in attrs
    if fitted and header.value("slicemapFitted") != 1:
        raise fail(where, f"attribute slicemapFitted is {header.value('slicemapFitted')}, the only value is 1 (a fitted grid)")
    md = {
        "format": "slicemap",
        "version": version,
        "width": header.value("slicemapWidth"),
        "height": header.value("slicemapHeight"),
        "slices": header.value("slicemapSlices"),
        "mode": _text(header, "slicemapMode", where),
        "grid_to_world": header.value("slicemapGridToWorld").tolist(),
        **({"world_to_grid": header.value("slicemapWorldToGrid").tolist()} if "slicemapWorldToGrid" in attrs else {}),
        "view": _json_object(header, "slicemapView", where),
        "slice_mapping": optional["slicemapSliceMapping"] or "linear",
        "source": optional["slicemapSource"],
        "source_sha256": optional["slicemapSourceSha256"],
        "tool_version": optional["slicemapToolVersion"],
        "meta": _json_object(header, "slicemapMeta", where) if "slicemapMeta" in attrs else {},
    }
    if fitted:
        md["column_range"] = {
            "channels": list(RANGE_CHANNELS), "dtype": RANGE_DTYPE,
            "shape": [2, md["height"], md["width"]], "order": RANGE_ORDER,
        }
    return md


def _check_image(header: ExrHeader, md: dict[str, Any], where: str) -> list[str]:
    """Check data window and channels against the metadata; return channel names in file order."""
    x0, y0, x1, y1 = header.value("dataWindow")
    width, height = x1 - x0 + 1, y1 - y0 + 1
    if (width, height) != (md["width"], md["height"]):
        raise fail(where, f"image is {width}x{height} pixels but slicemapWidth x slicemapHeight is {md['width']}x{md['height']}")
    words = md["slices"] // WORD_BITS
    fitted = "column_range" in md
    expected = channel_names(words) + (list(RANGE_CHANNELS) if fitted else [])
    present = [name for name, _, _, _ in header.channels]
    missing = [name for name in expected if name not in present]
    extra = [name for name in present if name not in expected]
    need = f"slicemapSlices {md['slices']} needs {words} UINT channels {expected[0]}..{channel_name(words - 1)}"
    if fitted:
        need += " and slicemapFitted the FLOAT channels near, far"
    if missing:
        raise fail(where, f"channel set does not match the slices: missing {', '.join(missing[:4])}{' ...' if len(missing) > 4 else ''} ({need})")
    if extra:
        hint = "; near/far need slicemapFitted 1" if not fitted and set(extra) & set(RANGE_CHANNELS) else ""
        raise fail(where, f"channel set does not match the slices: unexpected {', '.join(extra[:4])}{' ...' if len(extra) > 4 else ''} ({need}{hint})")
    for name, pixel_type, xs, ys in header.channels:
        if name in RANGE_CHANNELS:
            if pixel_type != FLOAT:
                kind = _PIXEL_TYPE_NAMES.get(pixel_type, f"type {pixel_type}")
                raise fail(where, f"channel {name} is {kind}, a fitted grid's range channels are FLOAT (32-bit)")
        elif pixel_type != UINT:
            kind = _PIXEL_TYPE_NAMES.get(pixel_type, f"type {pixel_type}")
            raise fail(where, f"channel {name} is {kind}, slicemap channels are UINT (32-bit unsigned)")
        if (xs, ys) != (1, 1):
            raise fail(where, f"channel {name} is subsampled ({xs}x{ys}); slicemap channels are not")
    return present


# -- pixel decoding --------------------------------------------------------------------------


def _undo_zip(raw: bytes) -> bytes:
    """Invert OpenEXR's ZIP pre-pass: byte predictor, then the even/odd byte split."""
    t = np.frombuffer(raw, dtype=np.uint8).copy()
    t[1:] -= np.uint8(128)  # wraps modulo 256, as the predictor does
    t = np.cumsum(t, dtype=np.uint8)
    out = np.zeros(t.size, dtype=np.uint8)
    half = (t.size + 1) // 2
    out[0::2] = t[:half]
    out[1::2] = t[half:]
    return out.tobytes()


def _chunk_table(buf: bytes, header: ExrHeader, names: list[str], md: dict[str, Any], where: str) -> list[tuple[int, int, int, int, int]]:
    """Check the offset table and every chunk header; return (row, lines, start, size, raw) each.

    Only 8-byte chunk headers are read, and every size is checked against the file (and, for
    NONE/ZIPS/ZIP, against what the pixels can compress to) before the image is allocated, so
    a small file that claims a huge image is refused at once.
    """
    compression = header.value("compression")
    lines = _COMPRESSIONS[compression][1]
    width, height = md["width"], md["height"]
    y_min = header.value("dataWindow")[1]
    row_bytes = len(names) * width * 4
    count = -(-height // lines)
    table_end = header.end + 8 * count
    if table_end > len(buf):
        raise fail(where, f"truncated: the file ends inside the table of {count} chunk offsets")
    offsets = struct.unpack_from(f"<{count}Q", buf, header.end)
    chunks = []
    seen = set()
    for offset in offsets:
        if offset < table_end or offset + 8 > len(buf):
            raise fail(where, f"truncated or damaged: a chunk offset ({offset}) points outside the file ({len(buf)} bytes)")
        y, size = struct.unpack_from("<ii", buf, offset)
        row = y - y_min
        if row < 0 or row >= height or row % lines or row in seen:
            raise fail(where, f"damaged: chunk at offset {offset} has scanline {y}, outside or misaligned in the data window")
        seen.add(row)
        n = min(lines, height - row)
        raw = n * row_bytes
        if size < 0 or offset + 8 + size > len(buf):
            raise fail(where, f"truncated: the chunk for scanline {y} needs {size} bytes past offset {offset + 8}, the file has {len(buf)}")
        if compression in _NATIVE and (
            (compression == NO_COMPRESSION and size != raw) or size > raw or size * _DEFLATE_MAX_RATIO + 64 < raw
        ):
            raise fail(where, f"damaged: the chunk for scanline {y} holds {size} bytes for {raw} bytes of pixels")
        chunks.append((row, n, offset + 8, size, raw))
    return chunks


def _planes(names: list[str]) -> list[int]:
    """File-order channel -> plane of the (Q + 2 if fitted) uint32 planes: word q, then near, far."""
    words = len([name for name in names if name not in RANGE_CHANNELS])
    order = channel_names(words) + list(RANGE_CHANNELS)
    return [order.index(name) for name in names]


def _split(planes: np.ndarray, names: list[str]) -> tuple[np.ndarray, np.ndarray | None]:
    """(words (Q, H, W) uint32, column range (2, H, W) float32 or None) from decoded planes."""
    words = len(names) - sum(name in RANGE_CHANNELS for name in names)
    if words == len(names):
        return planes, None
    return np.ascontiguousarray(planes[:words]), np.ascontiguousarray(planes[words:]).view(np.float32)


def _decode_native(buf: bytes, header: ExrHeader, names: list[str], md: dict[str, Any], where: str) -> np.ndarray:
    """The (Q [+ 2], H, W) uint32 planes (words, then the bits of near and far when fitted),
    from NONE/ZIPS/ZIP scanline chunks. FLOAT channels are 4 bytes too, decoded as their bits."""
    chunks = _chunk_table(buf, header, names, md, where)
    y_min = header.value("dataWindow")[1]
    height = md["height"]
    word_of = _planes(names)  # file order -> plane
    words = np.zeros((len(names), height, md["width"]), dtype=np.uint32)
    for row, n, start, size, raw in chunks:
        data = buf[start:start + size]
        if size < raw:  # a chunk that did not compress is stored as is
            inflater = zlib.decompressobj()
            try:
                data = inflater.decompress(data, raw)
            except zlib.error as exc:
                raise fail(where, f"damaged: the ZIP data of scanline {row + y_min} does not inflate ({exc})") from None
            if len(data) != raw or inflater.unconsumed_tail:
                raise fail(where, f"damaged: the ZIP data of scanline {row + y_min} inflates to {len(data)} bytes, not {raw}")
            data = _undo_zip(data)
        block = np.frombuffer(data, dtype="<u4").reshape(n, len(names), md["width"])
        # Image rows row..row+n-1 are grid rows H-1-row down to H-row-n: written reversed,
        # straight into the words, so the image is never held twice.
        for c, q in enumerate(word_of):
            words[q, height - row - n:height - row] = block[::-1, c, :]
    return words


def _decodeopenexr_module(buf: bytes, names: list[str], md: dict[str, Any], where: str) -> np.ndarray:
    """The words, like ``_decode_native``, for the other compressions, through OpenEXR."""
    OpenEXR = openexr_module(where)
    try:
        image = OpenEXR.File(io.BytesIO(buf), separate_channels=True)
        channels = image.channels()
        planes = [np.asarray(channels[name].pixels) for name in names]
    except Exception as exc:  # noqa: BLE001 - OpenEXR raises RuntimeError, ValueError, KeyError...
        raise fail(where, f"OpenEXR could not decode the pixels ({exc})") from None
    shape = (md["height"], md["width"])
    for name, plane in zip(names, planes):
        want = np.float32 if name in RANGE_CHANNELS else np.uint32
        if plane.dtype != want or plane.shape != shape:
            raise fail(where, f"OpenEXR decoded channel {name} as {plane.dtype} {plane.shape}, expected {np.dtype(want)} {shape}")
    by_name = {name: np.ascontiguousarray(plane).view(np.uint32) for name, plane in zip(names, planes)}
    order = sorted(names, key=lambda name: _planes(names)[names.index(name)])
    # image row r is grid row H-1-r
    return np.stack([by_name[name][::-1] for name in order])


def decode(buf: bytes, where: str) -> Slicemap:
    """A slicemap from the complete bytes of an EXR file."""
    try:
        header = parse_header(buf, where)
    except _Short:
        raise fail(where, "truncated: the file ends inside the EXR header") from None
    except _MultiPart:
        from .exr_parts import decode as decode_parts

        return decode_parts(buf, where)
    md = metadata_from_header(header, where)
    grid = check_metadata(md, where)
    names = _check_image(header, md, where)
    compression = header.value("compression")
    if compression in _NATIVE:
        words = _decode_native(buf, header, names, md, where)
    else:
        if compression in _COMPRESSIONS:  # unknown codes: left to OpenEXR's own checks
            _chunk_table(buf, header, names, md, where)
        words = _decodeopenexr_module(buf, names, md, where)
    words, column_range = _split(words, names)
    if column_range is not None:
        grid = fitted_grid(grid, column_range, where)
    return slicemap_of(md, grid, words, where)


def read(path: Path) -> Slicemap:
    """Read a slicemap EXR file."""
    path = Path(path)
    try:
        header, fp = _header_from_file(path)  # header first: a foreign file is refused unread
    except _MultiPart:
        return decode(_whole(path), str(path))
    with fp:
        md = metadata_from_header(header, str(path))
        check_metadata(md, str(path))
        _check_image(header, md, str(path))
        try:
            fp.seek(0)
            buf = fp.read()
        except OSError as exc:
            raise fail(path, f"cannot read ({exc.strerror or exc})") from None
    return decode(buf, str(path))


def _whole(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as exc:
        raise read_failure(path, exc) from None


def read_bytes(buf: bytes, where: str) -> Slicemap:
    """Read a slicemap EXR from bytes (stdin)."""
    return decode(buf, where)


def read_metadata(path: Path) -> dict[str, Any]:
    """The metadata dict from the header alone; the pixels are not read."""
    path = Path(path)
    try:
        header, fp = _header_from_file(path)
    except _MultiPart:
        from .exr_parts import read_metadata as parts_metadata

        return parts_metadata(_whole(path), str(path))
    fp.close()
    md = metadata_from_header(header, str(path))
    check_metadata(md, str(path))
    _check_image(header, md, str(path))
    return md


formats = {
    "exr": Format(
        name="exr",
        description="OpenEXR, one 32-bit UINT channel per word, grid in slicemap* header attributes",
        read=read,
        write=write,
        probe=probe,
        read_metadata=read_metadata,
        read_bytes=read_bytes,
        write_bytes=write_bytes,
    ),
}
