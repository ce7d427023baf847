"""Volume, centroid and an error bound of closed objects, from solid slicemaps.

Modules: ``estimate`` (the estimate and its boundary-voxel error bound, whole and per object;
its docstring says why the bound holds), ``fitted`` (the same on fitted grids, numba; imported
when a fitted slicemap is measured), ``run`` (the command as one call).
"""
from __future__ import annotations

from .estimate import (
    ObjectVolume, VolumeEstimate, boundary_voxels, estimate_volume, object_volumes, popcount_bytes, require_solid,
    voxel_centroid,
)
from .run import VolumeRun, report, run_volume

__all__ = [
    "ObjectVolume", "VolumeEstimate", "VolumeRun", "boundary_voxels", "estimate_volume", "object_volumes",
    "popcount_bytes", "report", "require_solid", "run_volume", "voxel_centroid",
]
