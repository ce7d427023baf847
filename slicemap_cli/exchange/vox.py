"""MagicaVoxel ``.vox``: models of at most 256 voxels per axis, placed by a scene graph.

A .vox file is ``'VOX '``, version 150, then a MAIN chunk whose children are, per model, a SIZE
chunk (x, y, z) and an XYZI chunk (one byte each of x, y, z and a palette index per set voxel),
then an RGBA palette. Every chunk is ``id, content bytes, children bytes, content, children``,
little-endian int32s. MagicaVoxel's z is up.

Writing: world x, y, z become .vox x, y, z (so y-up scenes lie on their back in the editor), each
set voxel gets palette index 1 (one grey colour; with ``voxelize --attributes color`` its entry of
a palette of at most 255 colours, ``colors.palette``), and only the bounding box of the set voxels is
kept: a .vox has no world frame and no voxel size. A box over 256 voxels on some axis is split
into models of up to 256^3; several models are placed with the scene graph of MagicaVoxel 0.99
(nTRN -> nGRP -> nTRN -> nSHP per model, translations ``_t``). A model's voxel v lands at
``t + v - size // 2`` in the scene (the model's pivot is its centre, as in ogt_vox and
MagicaVoxel), and the whole box is centred on the ground in x and y and stands on it in z. A
box larger than the editor's world is refused with the ``--resolution`` that would fit.

Reading: every model instance of the scene graph (rotations ``_r`` and translations ``_t``
composed down the tree; files without a graph put each model at the origin), unioned into one
box of unit voxels whose minimum corner is the world origin; that corner's scene position is
kept in ``meta['vox_origin']``. Palette indices are ignored: every voxel in a model is set.
"""
from __future__ import annotations

import logging
import math
import os
import struct
from typing import Any, Iterator

import numpy as np

from ..grid import MAX_DIMENSION
from ..io.registry import fail
from ..slicemap import Slicemap
from .base import Meter, Options
from .colors import record_dense, vox_palette
from .grids import from_world_dense, prepare, world_array, world_dense

log = logging.getLogger(__name__)

MAGIC = b"VOX "
VERSION = 150

#: Largest model MagicaVoxel opens, voxels per axis (XYZI coordinates are one byte each).
MODEL_MAX = 256

#: MagicaVoxel 0.99.5's world, voxels along x, y and z (up): -1000..1000 around the ground
#: centre, rendered above the ground only. Later versions allow 2048 x 2048 x 1024.
WORLD_MAX = (2000, 2000, 1000)

#: Palette index of every written voxel, and its colour (the RGBA chunk's entry i is index i+1).
COLOR_INDEX = 1
_GREY = (200, 200, 200, 255)

#: Union boxes larger than this many voxels are refused on reading (16 GiB of bools).
_READ_LIMIT = 1 << 34


def probe(head: bytes) -> bool:
    """True for bytes that start like a .vox file."""
    return head.startswith(MAGIC)


# -- writing -------------------------------------------------------------------------------

def encode(slicemap: Slicemap, where: str, options: Options) -> bytes:
    """The .vox bytes of an axis-aligned, cubic-voxel slicemap (see the module docstring)."""
    meter = Meter(options.progress, 2, 1, 6)
    slicemap = prepare(slicemap, options, where, target=".vox")
    xyz, _, _ = world_dense(slicemap)
    meter(0)
    colored = vox_palette(slicemap, where) if slicemap.attributes is not None else None
    if colored is not None:  # --attributes color: each voxel its palette entry (exchange.colors)
        records = world_array(slicemap, record_dense(slicemap))
        options.report["palette"] = colored[2]
    low = np.zeros(3, np.int64)
    if xyz.any():  # the box of the set voxels, from their projections on each axis
        spans = [np.flatnonzero(xyz.any(axis=tuple(b for b in range(3) if b != a))) for a in range(3)]
        low, high = np.array([v[0] for v in spans]), np.array([v[-1] for v in spans]) + 1
        box = xyz[low[0]:high[0], low[1]:high[1], low[2]:high[2]]
    else:  # an empty slicemap: one empty 1^3 model, which MagicaVoxel opens as an empty scene
        box = np.zeros((1, 1, 1), dtype=bool)
    shape = np.array(box.shape)
    limit = np.array(WORLD_MAX if options.split else (MODEL_MAX,) * 3)
    if np.any(shape > limit):
        raise fail(where, _too_big(slicemap, shape, limit, options.split))
    tiles = list(_tiles(box))
    meter(1)
    chunks = []
    for n, (offset, model) in enumerate(tiles):
        chunks.append(_chunk(b"SIZE", struct.pack("<3i", *model.shape)))
        found = np.argwhere(np.ascontiguousarray(model))  # contiguous: the same order, faster
        voxels = found.astype(np.uint8)
        index = np.full((len(voxels), 1), COLOR_INDEX, np.uint8)
        if colored is not None:
            at = found + low + offset
            index[:, 0] = colored[0][records[at[:, 0], at[:, 1], at[:, 2]]]
        xyzi = np.concatenate([voxels, index], axis=1)
        chunks.append(_chunk(b"XYZI", struct.pack("<i", len(xyzi)) + xyzi.tobytes()))
        meter(2, (n + 1) / len(tiles))
    if len(tiles) > 1:
        # Scene position of box voxel (0, 0, 0): the box centred on the ground in x and y.
        base = np.array([-(shape[0] // 2), -(shape[1] // 2), 0])
        chunks.extend(_scene_graph([base + offset + np.array(model.shape) // 2 for offset, model in tiles]))
        log.info("%s: %dx%dx%d voxels split into %d models of at most %d per axis",
                 where, *shape, len(tiles), MODEL_MAX)
    chunks.append(_chunk(b"RGBA", bytes(_GREY) * 256 if colored is None else colored[1]))
    data = MAGIC + struct.pack("<i", VERSION) + _chunk(b"MAIN", b"", b"".join(chunks))
    meter.done()
    return data


def _tiles(box: np.ndarray) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """(offset (3,), block) for each block of up to MODEL_MAX^3 with a set voxel, x fastest.

    An empty box gives one empty block, so that the file still has a model.
    """
    if not box.any():
        yield np.zeros(3, dtype=np.int64), box
        return
    counts = [math.ceil(n / MODEL_MAX) for n in box.shape]
    for tz in range(counts[2]):
        for ty in range(counts[1]):
            for tx in range(counts[0]):
                offset = np.array([tx, ty, tz]) * MODEL_MAX
                block = box[offset[0]:offset[0] + MODEL_MAX, offset[1]:offset[1] + MODEL_MAX,
                            offset[2]:offset[2] + MODEL_MAX]
                if block.any():
                    yield offset, block


def _too_big(slicemap: Slicemap, shape: np.ndarray, limit: np.ndarray, split: bool) -> str:
    grid = slicemap.grid
    longest = max(grid.width, grid.height, int(grid.view.get("requested_depth", grid.depth)))
    factor = float(np.min(limit / shape))
    resolution = max(1, math.floor(longest * factor))
    edge = float(grid.voxel_size.min()) / factor
    what = (f"MagicaVoxel's world of {limit[0]} x {limit[1]} x {limit[2]} voxels (x, y, z up)"
            if split else f"one MagicaVoxel model ({MODEL_MAX} per axis; without --no-split it "
                          f"is split into several models)")
    return (f"the set voxels span {shape[0]} x {shape[1]} x {shape[2]} (x, y, z), more than {what}; "
            f"voxelize with --resolution {resolution} or less, or convert with --resample "
            f"--voxel-size {edge * (1 + 1e-6):.6g}")


def _scene_graph(translations: list[np.ndarray]) -> list[bytes]:
    """nTRN 0 -> nGRP 1 -> (nTRN 2m+2 -> nSHP 2m+3 -> model m) for each translation, and a layer."""
    count = len(translations)
    chunks = [
        _transform_node(0, child=1, layer=-1, frame={}),
        _chunk(b"nGRP", struct.pack("<i", 1) + _dict({}) + struct.pack("<i", count)
               + struct.pack(f"<{count}i", *[2 * m + 2 for m in range(count)])),
    ]
    for m, t in enumerate(translations):
        chunks.append(_transform_node(2 * m + 2, child=2 * m + 3, layer=0,
                                      frame={"_t": " ".join(str(int(v)) for v in t)}))
        chunks.append(_chunk(b"nSHP", struct.pack("<i", 2 * m + 3) + _dict({}) + struct.pack("<ii", 1, m) + _dict({})))
    chunks.append(_chunk(b"LAYR", struct.pack("<i", 0) + _dict({}) + struct.pack("<i", -1)))
    return chunks


def _transform_node(node: int, child: int, layer: int, frame: dict[str, str]) -> bytes:
    # node id, attributes, child id, reserved (-1), layer id, 1 frame, frame attributes
    return _chunk(b"nTRN", struct.pack("<i", node) + _dict({}) + struct.pack("<iiii", child, -1, layer, 1) + _dict(frame))


def _dict(items: dict[str, str]) -> bytes:
    out = [struct.pack("<i", len(items))]
    for key, value in items.items():
        for text in (key, value):
            raw = text.encode("utf-8")
            out.append(struct.pack("<i", len(raw)) + raw)
    return b"".join(out)


def _chunk(name: bytes, content: bytes, children: bytes = b"") -> bytes:
    return name + struct.pack("<ii", len(content), len(children)) + content + children


# -- reading -------------------------------------------------------------------------------

class _Reader:
    """Bounds-checked little-endian reads from one chunk's content."""

    def __init__(self, data: bytes, where: str, what: str) -> None:
        self.data, self.where, self.what, self.offset = data, where, what, 0

    def take(self, fmt: str) -> tuple[Any, ...]:
        size = struct.calcsize(fmt)
        if self.offset + size > len(self.data):
            raise fail(self.where, f"truncated .vox {self.what} chunk")
        values = struct.unpack_from(fmt, self.data, self.offset)
        self.offset += size
        return values

    def text(self) -> str:
        (length,) = self.take("<i")
        if length < 0 or self.offset + length > len(self.data):
            raise fail(self.where, f"malformed string in .vox {self.what} chunk")
        raw = self.data[self.offset:self.offset + length]
        self.offset += length
        return raw.decode("utf-8", "replace")

    def dict(self) -> dict[str, str]:
        (count,) = self.take("<i")
        if count < 0 or count > len(self.data):
            raise fail(self.where, f"malformed dictionary in .vox {self.what} chunk")
        return {self.text(): self.text() for _ in range(count)}


def _chunks(data: bytes, where: str) -> list[tuple[bytes, bytes]]:
    """(id, content) of MAIN's children, in file order (nested children flattened)."""
    if len(data) < 20 or not data.startswith(MAGIC):
        raise fail(where, "not a MagicaVoxel file (no 'VOX ' magic)")
    (version,) = struct.unpack_from("<i", data, 4)
    if version not in (150, 200):
        raise fail(where, f"unsupported .vox version {version} (known: 150, 200)")
    if data[8:12] != b"MAIN":
        raise fail(where, "no MAIN chunk after the .vox header")
    found: list[tuple[bytes, bytes]] = []
    offset = 8
    end = len(data)
    while offset < end:
        if offset + 12 > end:
            raise fail(where, "truncated .vox chunk header")
        name = data[offset:offset + 4]
        content, children = struct.unpack_from("<ii", data, offset + 4)
        if content < 0 or children < 0 or offset + 12 + content + children > end:
            raise fail(where, f"truncated .vox {name.decode('ascii', 'replace')} chunk")
        if name != b"MAIN":
            found.append((name, data[offset + 12:offset + 12 + content]))
        # Step into children (MAIN's are the models) rather than over them.
        offset += 12 + content
    return found


def decode(data: bytes, where: str, options: Options) -> Slicemap:
    """Read .vox bytes into a slicemap of unit voxels looking along ``options.axis``."""
    models: list[tuple[np.ndarray, np.ndarray]] = []  # (size (3,), voxels (N, 3))
    nodes: dict[int, tuple[str, Any]] = {}
    size: np.ndarray | None = None
    for name, content in _chunks(data, where):
        what = name.decode("ascii", "replace")
        reader = _Reader(content, where, what)
        if name == b"SIZE":
            size = np.array(reader.take("<3i"), dtype=np.int64)
            if np.any(size < 1):
                raise fail(where, f"model size {size.tolist()} in .vox SIZE chunk is not positive")
        elif name == b"XYZI":
            if size is None:
                raise fail(where, ".vox XYZI chunk without a SIZE chunk before it")
            (count,) = reader.take("<i")
            if count < 0 or 4 + 4 * count > len(content):
                raise fail(where, "truncated .vox XYZI chunk")
            xyzi = np.frombuffer(content, dtype=np.uint8, count=4 * count, offset=4).reshape(count, 4)
            voxels = xyzi[:, :3].astype(np.int64)
            if count and np.any(voxels >= size):
                raise fail(where, f"a voxel of a .vox model lies outside its size {size.tolist()}")
            models.append((size, voxels[xyzi[:, 3] != 0]))
            size = None
        elif name == b"nTRN":
            (node,) = reader.take("<i")
            reader.dict()
            child, _, _, frames = reader.take("<iiii")
            frame = reader.dict() if frames > 0 else {}
            nodes[node] = ("transform", (child, _rotation(frame.get("_r"), where), _translation(frame.get("_t"), where)))
        elif name == b"nGRP":
            (node,) = reader.take("<i")
            reader.dict()
            (count,) = reader.take("<i")
            if count < 0 or count > len(content):
                raise fail(where, "malformed .vox nGRP chunk")
            nodes[node] = ("group", list(reader.take(f"<{count}i")))
        elif name == b"nSHP":
            (node,) = reader.take("<i")
            reader.dict()
            (count,) = reader.take("<i")
            shapes = []
            for _ in range(max(0, min(count, len(content)))):
                (model,) = reader.take("<i")
                reader.dict()
                shapes.append(model)
            nodes[node] = ("shape", shapes)
    if not models:
        raise fail(where, ".vox file has no models")
    instances = _instances(nodes, len(models), where) if nodes else [
        (m, np.eye(3, dtype=np.int64), np.zeros(3, dtype=np.int64)) for m in range(len(models))
    ]
    cells = []
    for model, rotation, translation in instances:
        model_size, voxels = models[model]
        low = voxels - model_size // 2
        # a rotated unit cell [low, low + 1] has its minimum corner at the smaller image corner
        cells.append(np.minimum(low @ rotation.T, (low + 1) @ rotation.T) + translation)
    every = np.concatenate(cells) if cells else np.zeros((0, 3), dtype=np.int64)
    if len(every) == 0:
        first_size = models[0][0]
        xyz = np.zeros(tuple(int(v) for v in first_size), dtype=bool)
        corner = -(first_size // 2)
    else:
        corner = every.min(axis=0)
        shape = every.max(axis=0) - corner + 1
        if np.any(shape > MAX_DIMENSION) or int(np.prod(shape)) > _READ_LIMIT:
            raise fail(where, f"the .vox models span {' x '.join(map(str, shape))} voxels, too many to read")
        xyz = np.zeros(tuple(int(v) for v in shape), dtype=bool)
        local = every - corner
        xyz[local[:, 0], local[:, 1], local[:, 2]] = True
    meta = {"source": os.path.basename(where), "imported_from": "vox", "vox_origin": [int(v) for v in corner]}
    return from_world_dense(xyz, np.zeros(3), 1.0, options.axis, "surface", meta)


def _instances(nodes: dict[int, tuple[str, Any]], model_count: int, where: str
               ) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """(model, rotation (3, 3), translation (3,)) for every shape reached from node 0."""
    found: list[tuple[int, np.ndarray, np.ndarray]] = []
    stack = [(0, np.eye(3, dtype=np.int64), np.zeros(3, dtype=np.int64), 0)]
    while stack:
        node, rotation, translation, depth = stack.pop()
        if depth > 64 or node not in nodes:
            raise fail(where, f".vox scene graph is broken (node {node} {'missing' if node not in nodes else 'nested too deep'})")
        kind, payload = nodes[node]
        if kind == "transform":
            child, r, t = payload
            # the child's frame inside the parent's: x -> R_parent (R x + t) + t_parent
            stack.append((child, rotation @ r, rotation @ t + translation, depth + 1))
        elif kind == "group":
            stack.extend((child, rotation, translation, depth + 1) for child in reversed(payload))
        else:
            for model in payload:
                if not 0 <= model < model_count:
                    raise fail(where, f".vox shape node refers to model {model}, the file has {model_count}")
                found.append((model, rotation, translation))
    return found


def _translation(text: str | None, where: str) -> np.ndarray:
    if text is None:
        return np.zeros(3, dtype=np.int64)
    try:
        values = [int(v) for v in text.split()]
    except ValueError:
        raise fail(where, f"malformed .vox translation {text!r}") from None
    if len(values) != 3:
        raise fail(where, f"malformed .vox translation {text!r}")
    return np.array(values, dtype=np.int64)


def _rotation(text: str | None, where: str) -> np.ndarray:
    """The signed permutation packed in a ``_r`` byte (bits 0-1 and 2-3: the column of row 0's
    and row 1's non-zero entry; bits 4, 5, 6: the signs of rows 0, 1, 2)."""
    if text is None:
        return np.eye(3, dtype=np.int64)
    try:
        bits = int(text)
    except ValueError:
        raise fail(where, f"malformed .vox rotation {text!r}") from None
    first, second = bits & 3, (bits >> 2) & 3
    if first > 2 or second > 2 or first == second:
        raise fail(where, f"malformed .vox rotation {text!r}")
    columns = [first, second, 3 - first - second]
    rotation = np.zeros((3, 3), dtype=np.int64)
    for row, column in enumerate(columns):
        rotation[row, column] = -1 if bits >> (4 + row) & 1 else 1
    return rotation


writers = {"vox": encode}
readers = {"vox": decode}
