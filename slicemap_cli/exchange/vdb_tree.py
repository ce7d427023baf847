"""The bytes of an OpenVDB file (format version 224, read by OpenVDB 6 and later): FloatGrids
(and Vec3SGrids, ``Blocks.components == 3``) of the standard Tree_float_5_4_3 / Tree_vec3s_5_4_3 (root -> 32^3 internal -> 16^3 internal -> 8^3 leaves), ZIP
compressed with active-value masks, built from per-8^3-block arrays.

Written here rather than through a library so that (1) the bytes are deterministic (OpenVDB
writes a random UUID; ours is a hash of the grids), (2) a level set's inactive inside is -background,
as OpenVDB's signedFloodFill leaves it (no Python binding on PyPI exposes that), and (3) a
2048^3 solid goes in as tiles without ever listing its voxels. docs/CONVERT.md gives the layout.

Conventions: VDB index (x, y, z) is our voxel (i, j, k); a node's children are in offset order
(x slowest, z fastest); a node mask's bit n is bit n % 64 of little-endian uint64 word n // 64.
"""
from __future__ import annotations

import hashlib
import struct
import zlib
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np

MAGIC = 0x56444220
FILE_VERSION = 224
LIBRARY_VERSION = (10, 0)
#: io::COMPRESS_ZIP | io::COMPRESS_ACTIVE_MASK
COMPRESSION = 0x1 | 0x2
#: Per-node metadata bytes of io::writeCompressedValues.
NO_MASK_OR_INACTIVE_VALS, NO_MASK_AND_MINUS_BG, MASK_AND_TWO_INACTIVE_VALS = 0, 1, 5
TREE_TYPE = "Tree_float_5_4_3"
TREE_TYPES = {1: TREE_TYPE, 3: "Tree_vec3s_5_4_3"}
LEAF, LOWER, UPPER = 3, 4, 5  # log2 of each node's children per axis
LOWER_SPAN, UPPER_SPAN = 1 << (LEAF + LOWER), 1 << (LEAF + LOWER + UPPER)  # 128, 4096 voxels

_POP8 = np.array([bin(n).count("1") for n in range(256)], dtype=np.uint16)


@dataclass
class Blocks:
    """A grid as 8^3 blocks: what ``write_file`` turns into a tree.

    Attributes
    ----------
    kind : (BX, BY, BZ) uint8
        0: all background (nothing written); 1: a uniform tile (``tile_value``, ``tile_active``);
        2: a leaf, row ``leaf_row[bx, by, bz]`` of the leaf arrays.
    leaf_masks : (N, 64) uint8
        Active-voxel masks, byte 8x + y holding bit z.
    leaf_values : (N, 512) float32, (N, 512, 3) float32 (a Vec3SGrid) or None
        Every voxel's value in offset order (x * 64 + y * 8 + z); None: 1.0 where active, the
        background elsewhere (a fog volume).
    components : 1 (FloatGrid) or 3 (Vec3SGrid: every tile value and the background are
        ``(v, v, v)`` of the scalar given, 0 for the colour grid).
    """

    kind: np.ndarray
    leaf_row: np.ndarray
    leaf_masks: np.ndarray
    leaf_values: Optional[np.ndarray]
    tile_value: float
    tile_active: bool
    background: float
    components: int = 1

    @property
    def active_voxels(self) -> int:
        tiles = int(np.count_nonzero(self.kind == 1)) * 512 if self.tile_active else 0
        return tiles + int(_POP8[self.leaf_masks].sum())


@dataclass
class GridSpec:
    """One grid of the file: its name, class ('fog volume' or 'level set'), index-to-world
    4x4 (column-vector convention, OpenVDB's index (x, y, z) is a voxel centre) and extra
    string metadata."""

    name: str
    grid_class: str
    index_to_world: np.ndarray
    blocks: Blocks
    metadata: dict[str, str] = field(default_factory=dict)


def fog_blocks(words: np.ndarray) -> Blocks:
    """Blocks of a fog volume from slicemap words (D/32, H, W) uint32: 1.0 in set voxels, full
    8^3 blocks as active tiles. Memory: one 32-slice slab at a time besides the masks of the
    partial blocks."""
    d32, height, width = words.shape
    bx, by = -(-width // 8), -(-height // 8)
    kind = np.zeros((bx, by, d32 * 4), dtype=np.uint8)
    rows = np.full(kind.shape, -1, dtype=np.int64)
    masks: list[np.ndarray] = []
    count = 0
    slab = np.zeros((by * 8, bx * 8), dtype="<u4")
    for d in range(d32):
        slab[:height, :width] = words[d]
        # bytes (y, x, b) -> blocks (bx, by, b) of 64 bytes ordered (x, y): bit z of byte 8x + y
        b4 = slab.view(np.uint8).reshape(by, 8, bx, 8, 4).transpose(2, 0, 4, 3, 1).reshape(bx, by, 4, 64)
        pop = _POP8[b4].sum(axis=-1)
        kind[:, :, 4 * d:4 * d + 4] = np.where(pop == 512, 1, np.where(pop > 0, 2, 0))
        partial = np.nonzero((pop > 0) & (pop < 512))
        if partial[0].size:
            masks.append(np.ascontiguousarray(b4[partial]))
            rows[partial[0], partial[1], 4 * d + partial[2]] = np.arange(count, count + partial[0].size)
            count += partial[0].size
    leaf_masks = np.concatenate(masks) if masks else np.zeros((0, 64), np.uint8)
    return Blocks(kind, rows, leaf_masks, None, 1.0, True, 0.0)


def level_set_blocks(sdf: np.ndarray, band: float) -> Blocks:
    """Blocks of a narrow-band level set from a (D, H, W) float32 signed distance (negative
    inside): the voxels with ``|d| < band`` are active; the others take
    -band inside and +band outside (inactive), and blocks entirely inside become inactive
    -band tiles."""
    depth, height, width = sdf.shape
    bx, by, bz = -(-width // 8), -(-height // 8), -(-depth // 8)
    padded = np.full((bz * 8, by * 8, bx * 8), np.inf, dtype=np.float32)
    padded[:depth, :height, :width] = sdf
    # (k, j, i) -> blocks (bx, by, bz) x (x, y, z)
    cube = padded.reshape(bz, 8, by, 8, bx, 8).transpose(4, 2, 0, 5, 3, 1).reshape(bx, by, bz, 512)
    active = np.abs(cube) < band
    inside = cube < 0
    any_active = active.any(axis=-1)
    kind = np.where(any_active, 2, np.where(inside.all(axis=-1), 1, 0)).astype(np.uint8)
    where = np.nonzero(any_active)
    rows = np.full(kind.shape, -1, dtype=np.int64)
    rows[where] = np.arange(where[0].size)
    values = cube[where]
    act = active[where]
    values = np.where(act, values, np.where(values < 0, np.float32(-band), np.float32(band))).astype(np.float32)
    masks = np.packbits(act.reshape(-1, 64, 8), axis=-1, bitorder="little").reshape(-1, 64)
    return Blocks(kind, rows, masks, values, -float(band), False, float(band))


def vector_blocks(ijk: np.ndarray, values: np.ndarray, size: tuple[int, int, int]) -> Blocks:
    """Blocks of a Vec3SGrid active exactly at the voxels ``ijk`` (N, 3) (i, j, k) with ``values``
    (N, 3) float32, background (0, 0, 0), no tiles, in a W x H x D grid ``size``."""
    kind = np.zeros(tuple(-(-int(s) // 8) for s in size), dtype=np.uint8)
    rows = np.full(kind.shape, -1, dtype=np.int64)
    ijk = np.asarray(ijk, dtype=np.int64)
    block, local = ijk // 8, ijk % 8
    flat = np.ravel_multi_index(tuple(block.T), kind.shape) if len(ijk) else np.zeros(0, np.int64)
    unique, row = np.unique(flat, return_inverse=True)
    kind.flat[unique] = 2
    rows.flat[unique] = np.arange(len(unique))
    offset = local[:, 0] * 64 + local[:, 1] * 8 + local[:, 2]
    leaf_values = np.zeros((len(unique), 512, 3), dtype=np.float32)
    leaf_values[row, offset] = values
    active = np.zeros((len(unique), 512), dtype=bool)
    active[row, offset] = True
    masks = np.packbits(active.reshape(-1, 64, 8), axis=-1, bitorder="little").reshape(-1, 64)
    return Blocks(kind, rows, masks, leaf_values, 0.0, False, 0.0, components=3)


# -- serialization ---------------------------------------------------------------------------

def _string(text: str) -> bytes:
    data = text.encode()
    return struct.pack("<I", len(data)) + data


def _meta(items: dict[str, tuple[str, bytes]]) -> bytes:
    """MetaMap::writeMeta: count, then (name, type name, uint32 size, value) sorted by name."""
    out = [struct.pack("<i", len(items))]
    for name in sorted(items):
        type_name, value = items[name]
        out += [_string(name), _string(type_name), struct.pack("<I", len(value)), value]
    return b"".join(out)


def _zip(data: bytes) -> bytes:
    """io::zipToStream: int64 size then zlib data, or -size then the raw bytes when zlib does not
    make them smaller."""
    packed = zlib.compress(data, 9)
    if len(packed) < len(data):
        return struct.pack("<q", len(packed)) + packed
    return struct.pack("<q", -len(data)) + data


def _mask_bytes(bits: np.ndarray) -> bytes:
    """NodeMask::save of a bool array in offset order."""
    return np.packbits(bits, bitorder="little").tobytes()


def _compressed_values(values: np.ndarray, active: np.ndarray, child: np.ndarray, background: float) -> bytes:
    """io::writeCompressedValues with COMPRESS_ZIP | COMPRESS_ACTIVE_MASK: a metadata byte, the
    inactive values and selection mask where needed, then the active values zipped."""
    inactive = ~active & ~child
    negative = inactive & (values < 0) if background != 0 else np.zeros_like(inactive)
    assert values.ndim == 1 or background == 0, "vector grids: background 0 only"
    if not negative.any():
        head = bytes([NO_MASK_OR_INACTIVE_VALS])
    elif negative.sum() == inactive.sum():
        head = bytes([NO_MASK_AND_MINUS_BG])
    else:
        head = bytes([MASK_AND_TWO_INACTIVE_VALS]) + struct.pack("<ff", background, -background) + _mask_bytes(negative)
    return head + _zip(values[active].astype("<f4").tobytes())


class _Writer:
    """Walks the node hierarchy of one grid, writing the topology and collecting the leaf buffers
    in the same (depth-first, offset) order."""

    def __init__(self, blocks: Blocks) -> None:
        self.b = blocks
        self.buffers: list[bytes] = []
        self._fog_cache: dict[int, bytes] = {}

    def leaf_buffer(self, row: int) -> bytes:
        mask = self.b.leaf_masks[row]
        if self.b.leaf_values is None:
            count = int(_POP8[mask].sum())
            if count not in self._fog_cache:
                self._fog_cache[count] = bytes([NO_MASK_OR_INACTIVE_VALS]) + _zip(b"\x00\x00\x80\x3f" * count)
            return mask.tobytes() + self._fog_cache[count]
        active = np.unpackbits(mask, bitorder="little").astype(bool)
        zero = np.zeros(512, bool)
        return mask.tobytes() + _compressed_values(self.b.leaf_values[row], active, zero, self.b.background)

    def node(self, kinds: np.ndarray, lower: bool, origin: tuple[int, int, int], sub: Any) -> bytes:
        """An internal node's topology. ``kinds`` (n, n, n): 0 background, 1 tile, 2 child."""
        child = (kinds == 2).ravel()
        tile = (kinds == 1).ravel()
        active = tile & self.b.tile_active
        values = np.where(tile, np.float32(self.b.tile_value), np.float32(self.b.background)).astype(np.float32)
        values[child] = 0.0
        if self.b.components > 1:
            values = np.repeat(values[:, None], self.b.components, axis=1)
        out = [_mask_bytes(child), _mask_bytes(active),
               _compressed_values(values, active, child, self.b.background)]
        for flat in np.nonzero(child)[0]:
            out.append(sub(np.unravel_index(flat, kinds.shape), origin))
        return b"".join(out)

    def lower(self, at: tuple[int, ...], origin: tuple[int, int, int]) -> bytes:
        x, y, z = (int(o) // 8 + int(a) * 16 for o, a in zip(origin, at))
        kinds = self.pad(x, y, z, 16)
        rows = self.b.leaf_row[x:x + 16, y:y + 16, z:z + 16]
        out = [self.node(kinds, True, (x * 8, y * 8, z * 8), lambda a, o: self.leaf_topology(rows, a))]
        return b"".join(out)

    def leaf_topology(self, rows: np.ndarray, at: tuple[int, ...]) -> bytes:
        row = int(rows[at])
        self.buffers.append(self.leaf_buffer(row))
        return self.b.leaf_masks[row].tobytes()

    def pad(self, x: int, y: int, z: int, n: int) -> np.ndarray:
        part = self.b.kind[x:x + n, y:y + n, z:z + n]
        if part.shape == (n, n, n):
            return part
        full = np.zeros((n, n, n), np.uint8)
        full[:part.shape[0], :part.shape[1], :part.shape[2]] = part
        return full


def _lower_kinds(kind: np.ndarray) -> np.ndarray:
    """Kinds of the 16^3 internal nodes: 1 where all 4096 blocks are tiles, 0 where all are
    background, else 2."""
    shape = [-(-s // 16) * 16 for s in kind.shape]
    full = np.zeros(shape, np.uint8)
    full[:kind.shape[0], :kind.shape[1], :kind.shape[2]] = kind
    return _group(full, 16)


def _group(kind: np.ndarray, n: int) -> np.ndarray:
    a, b, c = (s // n for s in kind.shape)
    grouped = kind.reshape(a, n, b, n, c, n)
    all_tile = (grouped == 1).all(axis=(1, 3, 5))
    none = (grouped == 0).all(axis=(1, 3, 5))
    return np.where(all_tile, 1, np.where(none, 0, 2)).astype(np.uint8)


def grid_bytes(spec: GridSpec, start: int) -> bytes:
    """One grid (descriptor, metadata, transform, topology, buffers) at file offset ``start``."""
    blocks = spec.blocks
    writer = _Writer(blocks)
    lower_kind = _lower_kinds(blocks.kind)
    shape = [-(-s // 32) * 32 for s in lower_kind.shape]
    upper_kind = np.zeros(shape, np.uint8)
    upper_kind[:lower_kind.shape[0], :lower_kind.shape[1], :lower_kind.shape[2]] = lower_kind
    root_kind = _group(upper_kind, 32)
    tiles, children = [], []
    for at in zip(*np.nonzero(root_kind)):
        origin = tuple(int(a) * UPPER_SPAN for a in at)
        (tiles if root_kind[at] == 1 else children).append(origin)
    n = blocks.components
    topo = [struct.pack("<i", 1), struct.pack(f"<{n}f", *[blocks.background] * n),
            struct.pack("<II", len(tiles), len(children))]
    for origin in tiles:
        topo.append(struct.pack(f"<3i{n}f?", *origin, *[blocks.tile_value] * n, blocks.tile_active))
    for origin in children:
        ux, uy, uz = (o // LOWER_SPAN for o in origin)
        kinds = upper_kind[ux:ux + 32, uy:uy + 32, uz:uz + 32]
        topo.append(struct.pack("<3i", *origin))
        # the upper node's tiles are 128^3 tiles; its children are the lower nodes
        topo.append(writer.node(kinds, False, origin, lambda a, o: writer.lower(a, o)))
    bbox_min, bbox_max = _active_bbox(blocks)
    matrix = np.asarray(spec.index_to_world, dtype=np.float64)
    meta = {
        "class": ("string", spec.grid_class.encode()),
        "name": ("string", spec.name.encode()),
        "file_bbox_min": ("vec3i", struct.pack("<3i", *bbox_min)),
        "file_bbox_max": ("vec3i", struct.pack("<3i", *bbox_max)),
        "file_voxel_count": ("int64", struct.pack("<q", blocks.active_voxels)),
    }
    meta.update({key: ("string", value.encode()) for key, value in spec.metadata.items()})
    head = (_string(spec.name) + _string(TREE_TYPES[blocks.components]) + _string(""))
    body_start = start + len(head) + 24
    body = [struct.pack("<I", COMPRESSION), _meta(meta),
            _string("AffineMap"), matrix.T.astype("<f8").tobytes()]  # OpenVDB's Mat4d is row-vector
    topology = b"".join(body) + b"".join(topo)
    buffers = b"".join(writer.buffers)
    block_pos = body_start + len(topology)
    end_pos = block_pos + len(buffers)
    return head + struct.pack("<3q", body_start, block_pos, end_pos) + topology + buffers


def _active_bbox(blocks: Blocks) -> tuple[list[int], list[int]]:
    """Index bounding box of the active voxels (of whole blocks for tiles)."""
    lo, hi = [0, 0, 0], [-1, -1, -1]
    occupied = blocks.kind == 2
    if blocks.tile_active:
        occupied = occupied | (blocks.kind == 1)
    found = np.nonzero(occupied)
    if found[0].size:
        lo = [int(f.min()) * 8 for f in found]
        hi = [int(f.max()) * 8 + 7 for f in found]
    return lo, hi


def write_file(grids: list[GridSpec], file_metadata: Optional[dict[str, str]] = None) -> bytes:
    """A whole .vdb file holding ``grids``; the UUID is derived from the grids' bytes."""
    meta = _meta({k: ("string", v.encode()) for k, v in (file_metadata or {}).items()})
    header_len = 8 + 4 + 8 + 1 + 36
    start = header_len + len(meta) + 4
    parts = []
    for spec in grids:
        part = grid_bytes(spec, start)
        parts.append(part)
        start += len(part)
    body = meta + struct.pack("<i", len(grids)) + b"".join(parts)
    digest = hashlib.sha256(body).hexdigest().upper()
    uuid = "-".join((digest[:8], digest[8:12], digest[12:16], digest[16:20], digest[20:32]))
    head = struct.pack("<qIIIB", MAGIC, FILE_VERSION, *LIBRARY_VERSION, 1) + uuid.encode()
    return head + body
