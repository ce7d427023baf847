"""``.ply`` points: the centre of every set voxel, in world coordinates.

Binary little-endian PLY with one ``vertex`` element of float64 x, y, z (float64 so that a
centre maps back to its voxel exactly, far from the origin too). Points come in slice order:
k (slice) slowest, then j (row), then i (column). Any grid works, perspective included: a
centre is ``grid_to_world`` applied to (i + 0.5, j + 0.5, k + 0.5). ``--mesh`` turns .ply
output into a mesh instead (see ``mesh.py``).
"""
from __future__ import annotations

import numpy as np

from ..slicemap import Slicemap
from .base import Decoder, Meter, Options, blocks
from .grids import prepare


def centres(slicemap: Slicemap) -> np.ndarray:
    """(N, 3) float64 world centres of the set voxels, k slowest then j then i."""
    k, j, i = np.nonzero(slicemap.to_dense())
    return _centres_of(slicemap, i, j, k)


def _centres_of(slicemap: Slicemap, i: np.ndarray, j: np.ndarray, k: np.ndarray) -> np.ndarray:
    uvw = np.stack([i, j, k], axis=1).astype(np.float64) + 0.5
    return slicemap.grid.to_world(uvw)


def encode(slicemap: Slicemap, where: str, options: Options) -> bytes:
    """Binary PLY of the voxel centres, made a block of points at a time."""
    meter = Meter(options.progress, 1, 2, 1)
    slicemap = prepare(slicemap, options, where)
    meter(0)
    k, j, i = np.nonzero(slicemap.to_dense())
    # world centres in one product: a matrix product's rows can round differently when it is
    # split into blocks (rotated grids), and the bytes must not depend on the block size
    centres = _centres_of(slicemap, i, j, k)
    meter(1)
    grid = slicemap.grid
    extra, properties = _attribute_columns(slicemap, (k, j, i))
    header = (
        "ply\n"
        "format binary_little_endian 1.0\n"
        "comment slicemap voxel centres, world coordinates\n"
        f"comment grid {grid.width}x{grid.height}x{grid.depth} ({slicemap.mode})\n"
        + "".join(f"comment material {i} {name}\n" for i, name in enumerate(_materials(slicemap)))
        + f"element vertex {len(centres)}\n"
        "property double x\n"
        "property double y\n"
        "property double z\n"
        + properties
        + "end_header\n"
    )
    fields = [("xyz", "<f8", (3,))] + [(name, values.dtype.str, values.shape[1:]) for name, values in extra]
    pieces = [header.encode("ascii")]
    for start, stop in blocks(len(centres)):
        points = np.ascontiguousarray(centres[start:stop], dtype="<f8")
        if not extra:
            pieces.append(points.tobytes())
        else:
            records = np.zeros(len(points), dtype=fields)
            records["xyz"] = points
            for name, values in extra:
                records[name] = values[start:stop]
            pieces.append(records.tobytes())
        meter(2, stop / len(centres))
    data = b"".join(pieces)
    meter.done()
    return data


def _materials(slicemap: Slicemap) -> list[str]:
    attrs = slicemap.attributes
    return list(attrs.materials) if attrs is not None and attrs.material is not None else []


def _attribute_columns(slicemap: Slicemap, kji: tuple[np.ndarray, np.ndarray, np.ndarray]
                       ) -> tuple[list[tuple[str, np.ndarray]], str]:
    """``voxelize --attributes``: per point (slice order) red, green, blue, alpha (uchar), nx, ny,
    nz (float) and material (int, -1: none; names in ``comment material`` lines)."""
    from .colors import attribute_arrays, record_dense

    values = attribute_arrays(slicemap)
    if not values:
        return [], ""
    order = record_dense(slicemap)[kji]  # slice order -> record
    extra, props = [], ""
    if "color" in values:
        extra.append(("rgba", values["color"][order].astype("u1")))
        props += "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty uchar alpha\n"
    if "normal" in values:
        extra.append(("normal", values["normal"][order].astype("<f4")))
        props += "property float nx\nproperty float ny\nproperty float nz\n"
    if "material" in values:
        extra.append(("material", values["material"][order].astype("<i4")))
        props += "property int material\n"
    return extra, props


writers = {"ply": encode}
readers: dict[str, Decoder] = {}
