"""Dense voxel arrays for numpy users: a bool ``.npy`` (format 'dense') and ``.npz``.

Axis order, both formats: ``occupancy[i, j, k]`` is voxel (i, j, k) of the grid, shape
(W, H, D), i.e. ``Slicemap.to_dense().transpose(2, 1, 0)``. For the default grids
(``--axis z``) i, j, k run along world x, y, z, so the array is indexed ``[x, y, z]`` as in
trimesh's ``VoxelGrid.matrix``. Every slice of the grid is there, including the empty ones that
pad the depth to a multiple of 32.

'dense' (.npy): the bool array alone, nothing about where it is. Since ``.npy`` already names
our uint32-word format, this one is chosen with ``--format dense``. Read back, it is taken as
[x, y, z] unit voxels with the minimum corner at the world origin.

.npz (zip of .npy members, deflated; fixed time stamps so that equal input gives equal bytes):

    occupancy      (W, H, D) bool, as above
    grid_to_world  (4, 4) float64, grid coordinates (u, v, w, 1) -> world (docs/FORMAT.md);
                   voxel (i, j, k) spans [i, i+1] x [j, j+1] x [k, k+1] in grid coordinates, so
                   trimesh's ``VoxelGrid(occupancy, grid_to_world @ translate(0.5, 0.5, 0.5))``
                   puts it in place
    metadata       0-d str: JSON {"grid": Grid.to_metadata(), "mode": ..., "meta": ...}

It carries any grid (rotated and perspective ones too) and reads back to the same slicemap.
"""
from __future__ import annotations

import io
import json
import logging
import os
import zipfile
from typing import Any

import numpy as np
from numpy.lib import format as npformat

from ..errors import FormatError, GridError
from ..grid import Grid, round_up_depth
from ..io.jsonvalues import json_default
from ..io.registry import fail
from ..slicemap import Slicemap
from .base import Meter, Options
from .grids import describe_misfit, from_world_dense, one_lattice

log = logging.getLogger(__name__)

#: Zip members get this time stamp (zip's earliest), so the bytes depend on the data alone.
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)

NPY_MAGIC = b"\x93NUMPY"
ZIP_MAGIC = b"PK\x03\x04"


def occupancy(slicemap: Slicemap) -> np.ndarray:
    """(W, H, D) bool: ``occupancy[i, j, k]`` is voxel (i, j, k)."""
    return np.ascontiguousarray(slicemap.to_dense().transpose(2, 1, 0))


def _npy_bytes(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    # np.ascontiguousarray would turn the 0-d metadata string into a 1-element array
    npformat.write_array(buffer, np.require(array, requirements="C"), version=(1, 0), allow_pickle=False)
    return buffer.getvalue()


def encode_dense(slicemap: Slicemap, where: str, options: Options) -> bytes:
    """A bool .npy of shape (W, H, D). It keeps no frame: a grid that is not axis-aligned cubes
    (perspective, rotated, stretched) is said to lose it, since it reads back as unit cubes."""
    meter = Meter(options.progress, 1, 1)
    slicemap = one_lattice(slicemap, options, where, "a dense .npy")
    misfit = describe_misfit(slicemap.grid)
    if misfit is not None:
        log.warning("%s: a dense .npy keeps no frame, and this grid is %s: its voxels read back as "
                    "axis-aligned unit cubes. .npz keeps the grid (or --resample for a world grid)",
                    where, misfit)
    dense = occupancy(slicemap)
    meter(0)
    data = _npy_bytes(dense)
    meter.done()
    return data


def encode_npz(slicemap: Slicemap, where: str, options: Options) -> bytes:
    """A .npz with occupancy, grid_to_world and metadata (see the module docstring)."""
    meter = Meter(options.progress, 1, 4)
    slicemap = one_lattice(slicemap, options, where, ".npz")
    try:
        metadata = json.dumps(
            {"grid": slicemap.grid.to_metadata(), "mode": slicemap.mode, "meta": slicemap.meta},
            sort_keys=True, allow_nan=False, default=json_default,
        )
    except (TypeError, ValueError) as exc:
        raise fail(where, f"slicemap meta cannot be stored as JSON ({exc})") from None
    members = {
        "occupancy": occupancy(slicemap),
        "grid_to_world": np.asarray(slicemap.grid.grid_to_world, dtype="<f8"),
        "metadata": np.array(metadata),
    }
    if slicemap.attributes is not None:
        members.update(_attribute_members(slicemap))
    meter(0)
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for n, (name, array) in enumerate(members.items()):
            info = zipfile.ZipInfo(name + ".npy", date_time=_ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            archive.writestr(info, _npy_bytes(array))
            meter(1, (n + 1) / len(members))
    data = buffer.getvalue()
    meter.done()
    return data


def _attribute_members(slicemap: Slicemap) -> dict[str, np.ndarray]:
    """``voxelize --attributes``: dense (W, H, D) arrays beside ``occupancy``: ``rgba`` uint8
    (sRGB + alpha, 0 where unset), ``labels`` int32 (material index, -1 where unset or none)
    with ``materials`` (names), ``normals`` float32 (W, H, D, 3)."""
    from .colors import attribute_arrays

    values = attribute_arrays(slicemap)
    i, j, k = values["ijk"].T
    shape = (slicemap.grid.width, slicemap.grid.height, slicemap.grid.depth)
    out: dict[str, np.ndarray] = {}
    if "color" in values:
        out["rgba"] = np.zeros(shape + (4,), np.uint8)
        out["rgba"][i, j, k] = values["color"]
    if "material" in values:
        out["labels"] = np.full(shape, -1, np.int32)
        out["labels"][i, j, k] = values["material"]
        out["materials"] = np.array(values["materials"], dtype=str)
    if "normal" in values:
        out["normals"] = np.zeros(shape + (3,), np.float32)
        out["normals"][i, j, k] = values["normal"]
    return out


def _load_npy(data: bytes, where: str) -> np.ndarray:
    try:
        return np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise fail(where, f"not a readable .npy array ({exc})") from None


def _as_bool(array: np.ndarray, where: str, what: str) -> np.ndarray:
    if array.ndim != 3 or min(array.shape, default=0) < 1:
        raise fail(where, f"{what} must be a non-empty 3-D array, got shape {array.shape}")
    if array.dtype == bool:
        return array
    if array.dtype.kind in "iuf":
        return array != 0
    raise fail(where, f"{what} must be bool or numeric, got dtype {array.dtype}")


def decode_dense(data: bytes, where: str, options: Options) -> Slicemap:
    """A 3-D bool (or numeric: non-zero is set) .npy as [x, y, z] unit voxels at the origin."""
    array = _load_npy(data, where)
    sidecar = where + ".json"
    if array.dtype == np.uint32 and os.path.isfile(sidecar):
        raise fail(where, f"is a slicemap file (uint32 words, grid in {os.path.basename(sidecar)}), not a "
                          f"dense voxel array: read it without --from dense")
    xyz = _as_bool(array, where, "a dense voxel array")
    meta = {"source": os.path.basename(where), "imported_from": "dense npy"}
    return from_world_dense(xyz, np.zeros(3), 1.0, options.axis, "surface", meta)


def decode_npz(data: bytes, where: str, options: Options) -> Slicemap:
    """A .npz written by ``encode_npz``; one with only 'occupancy' (and 'grid_to_world') also works."""
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as archive:
            members = {name: archive[name] for name in archive.files}
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
        raise fail(where, f"not a readable .npz archive ({exc})") from None
    if "occupancy" not in members:
        raise fail(where, f"no 'occupancy' array in the .npz (members: {', '.join(sorted(members)) or 'none'})")
    ijk = _as_bool(members["occupancy"], where, "'occupancy'")
    meta: dict[str, Any] = {"source": os.path.basename(where), "imported_from": "npz"}
    mode = "surface"
    if "metadata" in members:
        try:
            text = members["metadata"].item()
            if not isinstance(text, str):
                raise ValueError("'metadata' is not a string")
            described = json.loads(text)
            grid = Grid.from_metadata(described["grid"])
            mode = str(described.get("mode", mode))
            meta = dict(described.get("meta") or {})
        except (ValueError, KeyError, TypeError, GridError) as exc:
            raise fail(where, f"malformed .npz metadata ({exc})") from None
        if ijk.shape != (grid.width, grid.height, grid.depth):
            raise fail(where, f"'occupancy' has shape {ijk.shape}, the metadata's grid needs "
                              f"{(grid.width, grid.height, grid.depth)} (W, H, D)")
    elif "grid_to_world" in members:
        width, height, requested = ijk.shape
        try:
            grid = Grid(width, height, round_up_depth(requested), members["grid_to_world"],
                        {"kind": "npz", "requested_depth": int(requested)})
        except GridError as exc:
            raise fail(where, f"bad 'grid_to_world' ({exc})") from None
    else:
        return from_world_dense(ijk, np.zeros(3), 1.0, options.axis, mode, meta)
    dense = np.zeros(grid.shape, dtype=bool)
    dense[: ijk.shape[2]] = ijk.transpose(2, 1, 0)
    try:
        return Slicemap.from_dense(dense, grid, mode, meta)
    except FormatError as exc:
        raise fail(where, str(exc)) from None


writers = {"dense": encode_dense, "npz": encode_npz}
readers = {"dense": decode_dense, "npz": decode_npz}
