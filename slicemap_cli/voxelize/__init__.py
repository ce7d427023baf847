"""Voxelization: a scene and a grid in, a Slicemap out, on headless GL or on the CPU.

The modules, in the order a run goes through them:

- ``api``: ``voxelize``, ``fit_grid``, ``voxelize_robust``, the request checks and the backend
  registry (``BACKEND_RUNNERS``: 'gl', 'cpu').
- ``prepare``: the scene's triangles in grid coordinates (``grid_triangles``: transform, clip,
  float32 once), memory checks.
- ``gl_voxelizer``: ``GLVoxelizer``, the GL backend, which picks per run between
  ``gl_raster`` (rasterizer and logic-op blending, the paper's method) and ``gl_compute``
  (compute-shader scan); ``gl_common`` holds what both use. Shaders in ``shaders/``.
- ``cpu``: the CPU backend (numba) and the sampling rules both backends follow; ``ties``: the
  voxels where two correct implementations may differ (the tie mask GL is compared outside
  of); ``conservative_cpu``: the exact conservative voxelizer (triangle/box test).
- ``check``: a voxelization against the CPU oracles (``slicemap check``).
- ``stream``: grids bigger than memory, voxelized in row bands straight into the file.

Only ``api``, ``prepare`` and the GL modules load with the package; the numba modules, ``check``
and ``stream`` load when used.
"""
from .api import (
    BACKEND_RUNNERS,
    BACKENDS,
    VOXEL_MODES,
    RobustReport,
    axis_grids,
    check_request,
    fit_grid,
    voxelize,
    voxelize_robust,
)
from .gl_voxelizer import SCAN_ENV, GLVoxelizer, scan_path
from .prepare import CLIP_MARGIN, check_memory, clip_triangles, grid_triangles

__all__ = [
    "BACKEND_RUNNERS", "BACKENDS", "CLIP_MARGIN", "GLVoxelizer", "RobustReport", "SCAN_ENV", "VOXEL_MODES",
    "axis_grids", "check_memory", "check_request", "clip_triangles", "fit_grid", "grid_triangles", "scan_path",
    "voxelize", "voxelize_robust",
]
