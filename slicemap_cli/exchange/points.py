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
from .base import Decoder, Options
from .grids import prepare


def centres(slicemap: Slicemap) -> np.ndarray:
    """(N, 3) float64 world centres of the set voxels, k slowest then j then i."""
    k, j, i = np.nonzero(slicemap.to_dense())
    uvw = np.stack([i, j, k], axis=1).astype(np.float64) + 0.5
    return slicemap.grid.to_world(uvw)


def encode(slicemap: Slicemap, where: str, options: Options) -> bytes:
    """Binary PLY of the voxel centres."""
    slicemap = prepare(slicemap, options, where)
    points = np.ascontiguousarray(centres(slicemap), dtype="<f8")
    grid = slicemap.grid
    header = (
        "ply\n"
        "format binary_little_endian 1.0\n"
        "comment slicemap voxel centres, world coordinates\n"
        f"comment grid {grid.width}x{grid.height}x{grid.depth} ({slicemap.mode})\n"
        f"element vertex {len(points)}\n"
        "property double x\n"
        "property double y\n"
        "property double z\n"
        "end_header\n"
    )
    return header.encode("ascii") + points.tobytes()


writers = {"ply": encode}
readers: dict[str, Decoder] = {}
