"""``.binvox``: Patrick Min's run-length encoded voxel format (read by trimesh and viewvox).

A short ASCII header, then (value, count) byte pairs:

    #binvox 1
    dim N N N
    translate tx ty tz
    scale s
    data

Voxel (x, y, z) is the cube of edge ``s / N`` whose minimum corner is
``(tx, ty, tz) + s * (x, y, z) / N`` (the spec gives its centre, ``(i + 0.5) / N``, scaled by
``s`` and translated). Voxels are stored with y fastest, then z, then x:
``index = x * N * N + z * N + y``. The spec says the three dimensions "should all be equal", and
readers disagree when they are not (trimesh reshapes to (X, Z, Y), the ``binvox`` package to
the header's order), so grids are padded with empty voxels to a cube on writing.
"""
from __future__ import annotations

import logging
import os

import numpy as np

from ..io.registry import fail
from ..slicemap import Slicemap
from .base import Meter, Options
from .grids import from_world_dense, prepare, world_dense

log = logging.getLogger(__name__)

MAGIC = b"#binvox"

#: Longest run one (value, count) pair can hold.
_MAX_RUN = 255


def probe(head: bytes) -> bool:
    """True for bytes that start like a .binvox file."""
    return head.startswith(MAGIC)


def encode(slicemap: Slicemap, where: str, options: Options) -> bytes:
    """The .binvox bytes of an axis-aligned, cubic-voxel slicemap (see ``grids.prepare``)."""
    meter = Meter(options.progress, 2, 1, 2)
    slicemap = prepare(slicemap, options, where, target=".binvox")
    xyz, origin, edge = world_dense(slicemap)
    meter(0)
    size = max(xyz.shape)
    if xyz.shape != (size, size, size):
        cube = np.zeros((size, size, size), dtype=bool)
        cube[: xyz.shape[0], : xyz.shape[1], : xyz.shape[2]] = xyz
        log.info(
            "%s: padded the %dx%dx%d voxels (x, y, z) with empty ones to a %d^3 cube, "
            "since binvox grids are cubic", where, *xyz.shape, size,
        )
        xyz = cube
    # repr() of a Python float is the shortest text that reads back to the same double.
    tx, ty, tz = (repr(float(v)) for v in origin)
    header = (
        f"#binvox 1\ndim {size} {size} {size}\ntranslate {tx} {ty} {tz}\n"
        f"scale {float(edge[0]) * size!r}\ndata\n"
    ).encode("ascii")
    flat = xyz.transpose(0, 2, 1).ravel()
    meter(1)
    data = header + _run_lengths(flat)
    meter.done()
    return data


def _run_lengths(flat: np.ndarray) -> bytes:
    """(value, count) byte pairs of a flat bool array, runs split at 255."""
    if flat.size == 0:
        return b""
    starts = np.concatenate([[0], np.flatnonzero(flat[1:] != flat[:-1]) + 1])
    lengths = np.diff(np.concatenate([starts, [flat.size]]))
    pieces = (lengths + _MAX_RUN - 1) // _MAX_RUN
    values = np.repeat(flat[starts].astype(np.uint8), pieces)
    counts = np.full(int(pieces.sum()), _MAX_RUN, dtype=np.int64)
    # the last piece of each run holds what is left after the full 255s
    counts[np.cumsum(pieces) - 1] = lengths - _MAX_RUN * (pieces - 1)
    return np.stack([values, counts.astype(np.uint8)], axis=1).tobytes()


def decode(data: bytes, where: str, options: Options) -> Slicemap:
    """Read .binvox bytes into a slicemap looking along ``options.axis``.

    Version 2 files (set voxels with values 1..255) read as set wherever the value is not 0.
    Non-cubic ``dim`` lines are read as trimesh does: X Y Z, data in x-z-y order, voxel edge
    ``scale / max(X, Y, Z)``.
    """
    dims, translate, scale, offset = _header(data, where)
    payload = np.frombuffer(data, dtype=np.uint8, offset=offset)
    if payload.size % 2:
        raise fail(where, "truncated binvox data (odd number of bytes after 'data')")
    values, counts = payload[0::2], payload[1::2].astype(np.int64)
    need = int(np.prod(dims, dtype=np.int64))
    have = int(counts.sum())
    if have != need:
        raise fail(where, f"binvox data holds {have} voxels, 'dim {' '.join(map(str, dims))}' needs {need}")
    flat = np.repeat(values != 0, counts)
    xyz = flat.reshape(dims[0], dims[2], dims[1]).transpose(0, 2, 1)
    edge = scale / max(dims)
    meta = {"source": os.path.basename(where), "imported_from": "binvox"}
    return from_world_dense(xyz, translate, edge, options.axis, "surface", meta)


def _header(data: bytes, where: str) -> tuple[list[int], np.ndarray, float, int]:
    if not data.startswith(MAGIC):
        raise fail(where, "not a binvox file (no '#binvox' on the first line)")
    end = data.find(b"\n")
    if end < 0:
        raise fail(where, "truncated binvox header")
    first = data[:end].split()
    if len(first) > 1 and first[1] not in (b"1", b"2"):
        raise fail(where, f"unsupported binvox version {first[1].decode('ascii', 'replace')!r} (known: 1, 2)")
    fields: dict[str, list[str]] = {}
    offset = end + 1
    for _ in range(64):  # a real header has 4 more lines; a foreign file must not loop long
        stop = data.find(b"\n", offset)
        if stop < 0:
            break
        line = data[offset:stop].decode("ascii", "replace").split("#")[0].split()
        offset = stop + 1
        if not line:
            continue
        if line[0].lower() == "data":
            break
        fields[line[0].lower()] = line[1:]
    else:
        stop = -1
    if stop < 0:
        raise fail(where, "binvox header has no 'data' line")
    try:
        dims = [int(v) for v in fields["dim"]]
        translate = np.array(fields.get("translate", ["0", "0", "0"]), dtype=np.float64)
        scale = float(fields.get("scale", ["1"])[0])
    except KeyError:
        raise fail(where, "binvox header has no 'dim' line") from None
    except (ValueError, IndexError):
        raise fail(where, f"malformed binvox header field ({fields})") from None
    if len(dims) == 1:
        dims *= 3
    if len(dims) != 3 or min(dims) < 1:
        raise fail(where, f"binvox 'dim' must be three positive integers, got {fields['dim']}")
    if translate.shape != (3,) or not np.all(np.isfinite(translate)):
        raise fail(where, f"binvox 'translate' must be three numbers, got {fields.get('translate')}")
    if not (scale > 0 and np.isfinite(scale)):
        raise fail(where, f"binvox 'scale' must be a positive number, got {scale}")
    return dims, translate, scale, offset


writers = {"binvox": encode}
readers = {"binvox": decode}
