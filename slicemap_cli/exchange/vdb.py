"""OpenVDB (.vdb) and NanoVDB (.nvdb) volumes: what Blender, Houdini, Maya and most renderers read.

Writing (docs/CONVERT.md, "OpenVDB and NanoVDB"):

- fog (default, ``Options.vdb == "fog"``): one FloatGrid ``density``, class 'fog volume',
  1.0 in every set voxel, background 0; full 8^3 blocks (and full 128^3 and 4096^3 nodes) are
  active tiles, so a solid stays small.
- level set (``"level-set"``): one FloatGrid ``surface``, class 'level set', the signed distance
  in world units within ``Options.band`` voxels (active), ±band width elsewhere (background +,
  inside -). From a slicemap it is the distance transform of the bits
  (``sdf.distance_from_bits``); ``voxelize --vdb level-set`` and ``slicemap sdf`` pass the exact
  field of the triangles.
- index-to-world = ``grid_to_world @ translate(0.5, 0.5, 0.5)``: VDB index (i, j, k) is the
  centre of our voxel (i, j, k). Any affine grid goes (rotated and stretched ones keep their
  matrix, an OpenVDB AffineMap); perspective and fitted grids need ``--resample``.
- the grid's own description travels in a string metadata item ``slicemap`` (JSON), so that
  ``convert`` reads our files back onto the identical grid.

The .vdb bytes are ours (``vdb_tree``). A .nvdb is that grid converted by adobe-lagrange's
``lagrange.volume`` (the optional extra ``slicemap[vdb]``), uncompressed. Reading a .vdb (any
writer's) goes through ``lagrange.volume`` too: its first grid, sampled at every voxel of its
active bounding box (fog: set where the value is > 0; level set: set where it is < 0).
"""
from __future__ import annotations

import json
import os
import struct
from typing import Any

import numpy as np

from ..errors import FormatError, GridError
from ..grid import Grid, round_up_depth
from ..io.jsonvalues import json_default
from ..io.registry import fail
from ..slicemap import Slicemap
from .base import Options
from .grids import natural_edge
from .vdb_tree import GridSpec, fog_blocks, level_set_blocks, vector_blocks, write_file

#: The optional dependency and how to get it.
VDB_EXTRA = "pip install 'slicemap[vdb]' (adobe-lagrange), or make bootstrap-dev"

#: Voxels sampled per lagrange call when reading.
_READ_BATCH = 1 << 22

#: Grid names of the classes (and the colour grid of per-voxel attributes, see ``extra_grids``).
FOG_NAME, LEVEL_SET_NAME, COLOR_NAME = "density", "surface", "color"


def lagrange_volume(where: str) -> Any:
    try:
        import lagrange.volume as volume  # noqa: PLC0415
    except ImportError as exc:
        raise fail(where, f".nvdb files and reading .vdb need lagrange.volume: {VDB_EXTRA} ({exc})") from None
    return volume


def index_to_world(grid: Grid) -> np.ndarray:
    """VDB's index-to-world (column-vector 4x4): index (i, j, k) -> the centre of voxel (i, j, k)."""
    shift = np.eye(4)
    shift[:3, 3] = 0.5
    return grid.grid_to_world @ shift


def _check(slicemap: Slicemap, where: str, options: Options) -> Slicemap:
    from .grids import one_lattice, prepare

    grid = slicemap.grid
    if not grid.is_fitted and (not grid.is_affine or grid.eye_linear_ratio != 1.0) and not options.resample:
        raise fail(where, f"a VDB transform is affine and this grid is a perspective one; pass --resample to "
                          f"resample it into an axis-aligned world grid of voxel size "
                          f"{options.voxel_size or natural_edge(grid):.6g} (nearest voxel centre)")
    slicemap = one_lattice(slicemap, options, where, ".vdb")
    return prepare(slicemap, options, where) if options.resample else slicemap


def _description(slicemap: Slicemap, extra: dict[str, Any] | None = None) -> dict[str, str]:
    described = {"grid": slicemap.grid.to_metadata(), "mode": slicemap.mode, "meta": slicemap.meta}
    described.update(extra or {})
    return {"slicemap": json.dumps(described, sort_keys=True, allow_nan=False, default=json_default)}


def srgb_to_linear(rgb8: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 sRGB -> float32 linear RGB (IEC 61966-2-1), what Blender, Houdini and
    renderers expect in a volume's colour grid (they shade in linear light)."""
    c = rgb8.astype(np.float64) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


def extra_grids(slicemap: Slicemap) -> list[GridSpec]:
    """Further grids of the same file: with colour attributes (``voxelize --attributes color``),
    a Vec3SGrid ``color`` (class 'unknown', ``vector_type`` 'invariant'), linear RGB, on the
    same transform, active exactly at the set voxels (unsampled ones grey, ``colors.UNSAMPLED``)."""
    attrs = slicemap.attributes
    if attrs is None or attrs.color is None:
        return []
    from .colors import attribute_arrays

    arrays = attribute_arrays(slicemap)
    grid = slicemap.grid
    blocks = vector_blocks(arrays["ijk"], srgb_to_linear(arrays["color"][:, :3]), (grid.width, grid.height, grid.depth))
    meta = {"vector_type": "invariant", "color_space": "linear sRGB (from sRGB 8-bit attributes)"}
    return [GridSpec(COLOR_NAME, "unknown", index_to_world(grid), blocks, meta)]


def vdb_bytes(slicemap: Slicemap, where: str, options: Options) -> bytes:
    """The .vdb file of ``slicemap`` (fog) or of its level set (``options.vdb``)."""
    slicemap = _check(slicemap, where, options)
    transform = index_to_world(slicemap.grid)
    if options.vdb == "level-set":
        field = options.distance
        if field is None:
            from ..sdf import distance_from_bits

            field = distance_from_bits(slicemap, options.band)
        return level_set_file(field, _description(slicemap), extra_grids(slicemap))
    spec = GridSpec(FOG_NAME, "fog volume", transform, fog_blocks(slicemap.words), _description(slicemap))
    return write_file([spec] + extra_grids(slicemap), {"creator": "slicemap"})


def level_set_file(field: Any, description: dict[str, str] | None = None,
                   extra: list[GridSpec] | None = None) -> bytes:
    """The .vdb of a ``sdf.DistanceField`` (band voxels active; the whole grid for band None),
    then the ``extra`` grids (the colour grid)."""
    width = float(field.band_width) if field.band is not None else float(np.abs(field.values).max()) + field.voxel_edge
    blocks = level_set_blocks(field.values, width)
    meta = dict(description or {})
    meta["slicemap_sdf"] = json.dumps(field.metadata(), sort_keys=True, allow_nan=False, default=json_default)
    spec = GridSpec(LEVEL_SET_NAME, "level set", index_to_world(field.grid), blocks, meta)
    return write_file([spec] + list(extra or []), {"creator": "slicemap"})


def first_grid_only(data: bytes) -> bytes:
    """The .vdb bytes cut to the first grid (lagrange.volume loads one-grid files only): the grid
    count set to 1 and the file ended at the first grid's end offset, so every offset stays
    valid. Files that do not parse so are returned unchanged (lagrange then says why)."""
    try:
        count_at, pos = _first_grid_descriptor(data)
        grids, = struct.unpack_from("<i", data, count_at)
        if grids <= 1:
            return data
        end, = struct.unpack_from("<q", data, pos + 16)
        if not pos < end <= len(data):
            return data
    except (struct.error, ValueError, UnicodeDecodeError):
        return data
    return data[:count_at] + struct.pack("<i", 1) + data[count_at + 4:end]


def nvdb_from_vdb(data: bytes, where: str) -> bytes:
    """A NanoVDB file (uncompressed, one grid) of the first grid of a .vdb file's bytes."""
    volume = lagrange_volume(where)
    try:
        return bytes(volume.Grid.load(first_grid_only(data)).to_buffer("nvdb", volume.Compression.Uncompressed))
    except (RuntimeError, ValueError) as exc:
        raise fail(where, f"lagrange.volume could not make the NanoVDB grid ({exc})") from None


def encode_vdb(slicemap: Slicemap, where: str, options: Options) -> bytes:
    return vdb_bytes(slicemap, where, options)


def encode_nvdb(slicemap: Slicemap, where: str, options: Options) -> bytes:
    lagrange_volume(where)  # before the work: the message names the extra
    return nvdb_from_vdb(vdb_bytes(slicemap, where, options), where)


# -- reading ---------------------------------------------------------------------------------

def _our_description(data: bytes) -> dict[str, Any] | None:
    """The ``slicemap`` metadata item of the first grid, when the file is one of ours."""
    try:
        _, pos = _first_grid_descriptor(data)
        grid_pos, = struct.unpack_from("<q", data, pos)
        pos = grid_pos + 4  # compression flags
        count, = struct.unpack_from("<i", data, pos)
        pos += 4
        for _ in range(count):
            name, type_name, value, pos = _meta_item(data, pos)
            if name == "slicemap" and type_name == "string":
                return json.loads(value.decode())
    except (struct.error, ValueError, UnicodeDecodeError):
        return None
    return None


def _first_grid_descriptor(data: bytes) -> tuple[int, int]:
    """(offset of the grid count, offset of the first grid's three offsets: grid, block, end)
    in a .vdb file's bytes, past the header, the file metadata and the grid's three names."""
    pos = 8 + 4 + 8 + 1 + 36
    count, = struct.unpack_from("<i", data, pos)
    pos += 4
    for _ in range(count):
        pos = _skip_meta_item(data, pos)
    count_at = pos
    pos += 4
    for _ in range(3):  # unique name, type, instance parent
        size, = struct.unpack_from("<I", data, pos)
        pos += 4 + size
    return count_at, pos


def _meta_item(data: bytes, pos: int) -> tuple[str, str, bytes, int]:
    parts = []
    for _ in range(3):
        size, = struct.unpack_from("<I", data, pos)
        if size > len(data):
            raise ValueError("metadata item past the end")
        parts.append(data[pos + 4:pos + 4 + size])
        pos += 4 + size
    return parts[0].decode(), parts[1].decode(), parts[2], pos


def _skip_meta_item(data: bytes, pos: int) -> int:
    return _meta_item(data, pos)[3]


def decode_vdb(data: bytes, where: str, options: Options) -> Slicemap:
    """The first grid of a .vdb file as a slicemap (see the module docstring)."""
    if data[:4] != b" BDV":
        raise fail(where, "not an OpenVDB file (no ' BDV' magic)")
    volume = lagrange_volume(where)
    try:
        vdb = volume.Grid.load(first_grid_only(data))
    except (RuntimeError, ValueError) as exc:
        raise fail(where, f"not a readable OpenVDB file ({exc})") from None
    level_set = vdb.grid_class == volume.GridClass.LevelSet
    matrix = np.asarray(vdb.transform, dtype=np.float64)
    described = _our_description(data)
    grid = None
    if described is not None:
        try:
            grid = Grid.from_metadata(described["grid"])
            lo = np.zeros(3, dtype=np.int64)
            size = (grid.width, grid.height, grid.depth)
            if not np.allclose(index_to_world(grid), matrix, rtol=1e-12, atol=1e-12 * np.abs(matrix).max()):
                grid = None
        except (KeyError, TypeError, ValueError, GridError):
            grid = None
    if grid is None:
        box = np.asarray(vdb.bbox_index, dtype=np.int64)
        if vdb.num_active_voxels == 0 or np.any(box[1] < box[0]):
            raise fail(where, f"grid {vdb.name!r} has no active voxels")
        lo, size = box[0], tuple(int(s) for s in box[1] - box[0] + 1)
        shift = np.eye(4)
        shift[:3, 3] = lo - 0.5
        try:
            grid = Grid(size[0], size[1], round_up_depth(size[2]), matrix @ shift,
                        {"kind": "vdb", "grid": vdb.name, "requested_depth": size[2]})
        except GridError as exc:
            raise fail(where, f"unusable transform ({exc})") from None
    dense = np.zeros(grid.shape, dtype=bool)
    plane = np.stack(np.meshgrid(np.arange(size[0]), np.arange(size[1]), indexing="xy"), -1).reshape(-1, 2)
    per = max(1, _READ_BATCH // len(plane))
    for k0 in range(0, size[2], per):
        ks = np.arange(k0, min(k0 + per, size[2]))
        points = np.empty((len(ks) * len(plane), 3), dtype=np.int32)
        points[:, :2] = np.tile(plane, (len(ks), 1)) + lo[:2]
        points[:, 2] = np.repeat(ks, len(plane)) + lo[2]
        values = np.asarray(vdb.sample_trilinear_index_space(points))
        inside = values < 0 if level_set else values > 0
        dense[k0:k0 + len(ks)] = inside.reshape(len(ks), size[1], size[0])
    mode = str(described.get("mode", "solid")) if described else ("solid" if level_set else "surface")
    meta = dict(described.get("meta") or {}) if described else {}
    meta.setdefault("source", os.path.basename(where))
    meta["imported_from"] = f"vdb {'level set' if level_set else 'fog'} {vdb.name!r}"
    return Slicemap.from_dense(dense, grid, mode, meta)


writers = {"vdb": encode_vdb, "nvdb": encode_nvdb}
readers = {"vdb": decode_vdb}
