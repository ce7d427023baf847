"""Scene + grid -> Slicemap, on headless GL or on the CPU: the voxelize package's entry points.

Both backends follow the same sampling rules (see ``cpu``): pixel-centre coverage, the
fragment's depth w in grid units, surface = bit floor(w) OR-combined, solid = bits of the slices
whose centres lie beyond w XOR-combined. On a fitted grid (``fit_grid``) w is first remapped
into the fragment's column range, with the same float32 ranges on both backends. The triangles
are moved into grid coordinates once, in float64, then rounded to float32
(``prepare.grid_triangles``); both backends see exactly those float32 positions.

A backend is a name in ``BACKEND_RUNNERS``: a function from those triangles to the words. The
CPU one imports its numba kernels on first use (their import costs start-up time).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from .. import gl
from ..errors import GridError, SlicemapError
from ..grid import Grid, round_up_depth
from ..scene import Scene
from ..slicemap import Slicemap
from ..timings import Progress, Timings
from .gl_voxelizer import GLVoxelizer
from .prepare import available_memory, check_memory, grid_triangles, triangle_corners

VOXEL_MODES = ("surface", "solid", "conservative")

#: ``runner(vertices, faces, grid, mode, ctx, timings, progress) -> words`` (D/32, H, W) uint32,
#: from ``grid_triangles``' float32 vertices and uint32 faces.
BackendRunner = Callable[[np.ndarray, np.ndarray, Grid, str, Any, Timings, Progress | None], np.ndarray]


def _run_gl(vertices: np.ndarray, faces: np.ndarray, grid: Grid, mode: str, ctx: Any, timings: Timings,
            progress: Progress | None) -> np.ndarray:
    """On ``ctx``'s own voxelizer, or on a context made and released here."""
    if ctx is not None:
        return GLVoxelizer.of(ctx).run(vertices, faces, grid, mode, timings, progress)
    with gl.context() as own_ctx:
        return GLVoxelizer(own_ctx).run(vertices, faces, grid, mode, timings, progress)


def _run_cpu(vertices: np.ndarray, faces: np.ndarray, grid: Grid, mode: str, ctx: Any, timings: Timings,
             progress: Progress | None) -> np.ndarray:
    """The numba kernels: ``cpu`` for surface and solid (small regular jobs: the same rules in
    ``cpu_numpy``), ``conservative_cpu`` for conservative (regular or fitted). ``ctx`` is not used."""
    with timings.timed("raster"):
        if mode == "conservative" and grid.is_fitted:
            from .conservative_cpu import conservative_fitted_cpu

            words = conservative_fitted_cpu(triangle_corners(vertices, faces), grid.width, grid.height,
                                            grid.depth, grid.column_range)
        elif mode == "conservative":
            from .conservative_cpu import conservative_cpu

            words = conservative_cpu(triangle_corners(vertices, faces), grid.width, grid.height, grid.depth)
        else:
            from .cpu_numpy import plan_small, voxelize_numpy

            # a small job in numpy rather than pay numba's start (~1 s) for milliseconds of work
            plan = plan_small(vertices, faces, grid, mode)
            words = voxelize_numpy(vertices, faces, grid, mode, plan) if plan is not None else None
            if words is None:
                from .cpu import voxelize_cpu_indexed

                words = voxelize_cpu_indexed(vertices, faces, grid, mode)
    if progress:
        progress(1, 1)
    return words


#: The backends by name: 'gl' rasterizes on a headless EGL context, 'cpu' runs the same rules in numba.
BACKEND_RUNNERS: dict[str, BackendRunner] = {"gl": _run_gl, "cpu": _run_cpu}
BACKENDS = tuple(BACKEND_RUNNERS)


def check_request(grid: Grid, mode: str, backend: str | None = None) -> None:
    """Refuse an unknown mode or backend, and conservative mode on a perspective grid."""
    if mode not in VOXEL_MODES:
        raise SlicemapError(f"unknown mode {mode!r} (known: {', '.join(VOXEL_MODES)})")
    if backend is not None and backend not in BACKENDS:
        raise SlicemapError(f"unknown backend {backend!r} (known: {', '.join(BACKENDS)})")
    if mode == "conservative" and not grid.is_affine:
        raise GridError("--mode conservative needs an orthographic grid (not --eye/--look-at)")


def fit_grid(scene: Scene, grid: Grid, mode: str = "surface") -> Grid:
    """``grid`` fitted to ``scene``: each column's D slices span just its geometry's depth.

    The pre-pass (``cpu.depth_range_cpu``, numba) runs the sampling rules of ``mode`` on the
    regular grid: surface, from the nearest to the farthest covered fragment in the grid; solid,
    from the first to the last crossing (so every inside voxel centre lies within);
    conservative, the least and greatest depth of any triangle within the closed column
    (``conservative_cpu.conservative_range_cpu``, so every voxel the regular grid's
    conservative set has lies within). A column spans at least ``cpu.MIN_SPAN`` regular slice;
    columns with no geometry are empty. Both backends then voxelize into exactly these float32
    ranges. Conservative mode needs an orthographic grid.
    """
    from .cpu import depth_range_cpu

    check_request(grid, mode)
    base = grid.base()
    # Only the ranges are held here, not the grid's bits (a streamed grid may exceed memory):
    # (2, H, W) float32 out, and three (H, W) 8-byte planes while fitting.
    needed = 32 * base.width * base.height
    available = available_memory()
    if available is not None and needed * 1.25 > available:
        raise GridError(f"fitting a {base.width}x{base.height} grid's column ranges needs {needed / 2**30:.1f} GiB, "
                        f"{available / 2**30:.1f} GiB available; use a smaller --resolution")
    vertices, faces = grid_triangles(scene, base)
    if mode == "conservative":
        from .conservative_cpu import conservative_range_cpu

        column_range = conservative_range_cpu(triangle_corners(vertices, faces), base.width, base.height,
                                              base.depth)
    else:
        column_range = depth_range_cpu(triangle_corners(vertices, faces), base.width, base.height, base.depth,
                                       mode, base.eye_linear_ratio)
    return base.fitted(column_range)


def voxelize(
    scene: Scene,
    grid: Grid,
    mode: str = "surface",
    backend: str = "gl",
    ctx: Any = None,
    timings: Timings | None = None,
    progress: Progress | None = None,
) -> Slicemap:
    """Voxelize ``scene`` into ``grid``.

    Parameters
    ----------
    scene : Scene
        World-space triangles.
    grid : Grid
        Where the voxels are; see ``Grid.for_bounds``. A fitted grid (``fit_grid``) puts each
        column's slices over its own depth range; fragments outside a column's range (geometry
        the range was not fitted to) are clamped into its first or last slice.
    mode : {'surface', 'solid', 'conservative'}
        'surface' is the paper's method: one voxel per covered pixel centre per triangle, so steep
        or small triangles leave holes. 'solid' fills closed meshes by parity at voxel centres.
        'conservative': every voxel whose box touches a triangle (orthographic grids, regular or
        fitted).
    backend : {'gl', 'cpu'}
        'gl' rasterizes on a headless EGL context (``ctx``, or one made and released here);
        'cpu' runs the exact same rules in numba.
    timings : Timings, optional
        Receives seconds per stage (upload, raster, readback).
    progress : callable(done, total), optional
        Called after each pass/tile.
    """
    check_request(grid, mode, backend)
    check_memory(grid)
    timings = timings if timings is not None else Timings()
    with timings.timed("transform"):
        vertices, faces = grid_triangles(scene, grid)
    words = BACKEND_RUNNERS[backend](vertices, faces, grid, mode, ctx, timings, progress)
    meta = {
        "source": scene.source.rsplit("/", 1)[-1] if scene.source else "",
        "source_sha256": scene.sha256,
        "objects": scene.object_names(),
        "backend": backend,
    }
    return Slicemap(words, grid, mode, meta)


def axis_grids(grid: Grid) -> list[tuple[Grid, tuple[int, int, int]]]:
    """The same voxels seen along u, v and w: [(grid, axes back to (D, H, W))].

    Each grid's columns run along one of ``grid``'s axes (a cyclic permutation keeps the frame
    right-handed); its depth is rounded up to a multiple of 32, past the far side. The tuple
    transposes its dense (D', H', W') array back to ``grid``'s (D, H, W) order, after cropping
    axis 0 to the original extent.
    """
    if not grid.is_affine:
        raise GridError("--robust needs an orthographic grid")
    m = grid.grid_to_world
    out = [(grid, (0, 1, 2))]
    # columns along u: (u', v', w') = (v, w, u); voxel (i, j, k) is (j, k, i) there
    along_u = np.eye(4)
    along_u[:, 0], along_u[:, 1], along_u[:, 2], along_u[:, 3] = m[:, 1], m[:, 2], m[:, 0], m[:, 3]
    out.append((Grid(grid.height, grid.depth, round_up_depth(grid.width), along_u,
                     dict(grid.view, kind="robust", along="u")), (1, 2, 0)))
    # columns along v: (u', v', w') = (w, u, v); voxel (i, j, k) is (k, i, j) there
    along_v = np.eye(4)
    along_v[:, 0], along_v[:, 1], along_v[:, 2], along_v[:, 3] = m[:, 2], m[:, 0], m[:, 1], m[:, 3]
    out.append((Grid(grid.depth, grid.width, round_up_depth(grid.height), along_v,
                     dict(grid.view, kind="robust", along="v")), (2, 0, 1)))
    return out


@dataclass
class RobustReport:
    """What the three-axis vote saw: columns with an odd number of crossings, per axis."""

    odd_columns: dict[str, int]
    columns: dict[str, int]
    changed_voxels: int  # voxels where the vote differs from the single-axis (w) result

    def to_dict(self) -> dict[str, Any]:
        return {"odd_columns": self.odd_columns, "columns": self.columns, "changed_voxels": self.changed_voxels}


def voxelize_robust(
    scene: Scene,
    grid: Grid,
    backend: str = "gl",
    ctx: Any = None,
    timings: Timings | None = None,
    progress: Progress | None = None,
) -> tuple[Slicemap, RobustReport]:
    """Solid voxels of a mesh that may not be watertight: parity along u, v and w, majority vote.

    A hole or a doubled crossing flips the parity of the rest of one column along one axis; the
    other two axes see that voxel through other columns, so the vote repairs isolated defects
    (holes smaller than the distance between crossings). Needs three dense bool grids of the
    grid's size in memory.
    """
    from .cpu import count_fragments

    if grid.is_fitted:
        raise GridError("--robust needs a regular grid (not --grid fitted)")
    timings = timings if timings is not None else Timings()
    votes = np.zeros(grid.shape, dtype=np.uint8)
    odd, columns, along_w = {}, {}, None
    for (view, axes), name in zip(axis_grids(grid), ("w", "u", "v")):
        solid = voxelize(scene, view, mode="solid", backend=backend, ctx=ctx, timings=timings, progress=progress)
        extent = {"w": grid.depth, "u": grid.width, "v": grid.height}[name]
        dense = solid.to_dense()[:extent].transpose(axes)
        if name == "w":
            along_w = dense
        votes += dense
        with timings.timed("parity"):
            vertices, faces = grid_triangles(scene, view)
            crossings = count_fragments(triangle_corners(vertices, faces), view.width, view.height)
        odd[name] = int(np.count_nonzero(crossings & 1))
        columns[name] = int(view.width * view.height)
    voted = votes >= 2
    result = Slicemap.from_dense(voted, grid, "solid")
    result.meta.update({
        "source": scene.source.rsplit("/", 1)[-1] if scene.source else "",
        "source_sha256": scene.sha256,
        "objects": scene.object_names(),
        "backend": backend,
        "robust": True,
    })
    report = RobustReport(odd, columns, int(np.count_nonzero(voted != along_w)))
    return result, report
