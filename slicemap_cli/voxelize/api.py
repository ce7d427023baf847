"""Scene + grid -> Slicemap, on headless GL or on the CPU.

Both backends follow the same sampling rules (see ``raster_cpu``): pixel-centre coverage, the
fragment's depth w in grid units, surface = bit floor(w) OR-combined, solid = bits of the slices
whose centres lie beyond w XOR-combined. On a fitted grid (``fit_grid``) w is first remapped
into the fragment's column range, with the same float32 ranges on both backends. The triangles
are moved into grid coordinates once, in float64, then rounded to float32; both backends see
exactly those float32 positions.
"""
from __future__ import annotations

import contextlib
import logging
import os
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator

import numpy as np

from . import gl
from .errors import GridError, SlicemapError
from .grid import WORD_BITS, Grid, round_up_depth
from .scene import Scene
from .slicemap import Slicemap

log = logging.getLogger(__name__)

BACKENDS = ("gl", "cpu")
VOXEL_MODES = ("surface", "solid", "conservative")

#: Largest render target edge: 8 RGBA32UI targets of 2048^2 are 512 MiB per pass.
MAX_TILE = 2048

Progress = Callable[[int, int], None]


@dataclass
class Timings:
    """Seconds per stage, filled in as a run goes.

    With ``gpu=True`` the GL voxelizer also times each draw and dispatch with a GL timer query
    (GL_TIME_ELAPSED: the GPU's own time for it) into ``gpu_passes``, as {'what', 'seconds'}.
    Reading a query waits for the GPU, so this is for measuring, not for production runs.
    """

    stages: dict[str, float] = field(default_factory=dict)
    gpu: bool = False
    gpu_passes: list[dict[str, Any]] = field(default_factory=list)

    def add(self, stage: str, seconds: float) -> None:
        self.stages[stage] = self.stages.get(stage, 0.0) + seconds

    def timed(self, stage: str) -> "_Timer":
        return _Timer(self, stage)

    def gpu_timed(self, ctx: Any, what: str) -> Any:
        """Context manager around GL work: its GPU time goes to ``gpu_passes`` (when ``gpu``)."""
        return _GPUTimer(self, ctx, what) if self.gpu else contextlib.nullcontext()

    def summary(self) -> str:
        return ", ".join(f"{k} {v * 1000:.1f} ms" for k, v in self.stages.items())


class _Timer:
    def __init__(self, timings: Timings, stage: str) -> None:
        self.timings, self.stage = timings, stage

    def __enter__(self) -> "_Timer":
        self.start = time.perf_counter()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.timings.add(self.stage, time.perf_counter() - self.start)


class _GPUTimer:
    def __init__(self, timings: Timings, ctx: Any, what: str) -> None:
        self.timings, self.what = timings, what
        # one query object per context, reused (moderngl gives queries no release)
        self.query = getattr(ctx, "_slicemap_timer", None)
        if self.query is None:
            self.query = ctx._slicemap_timer = ctx.query(time=True)

    def __enter__(self) -> "_GPUTimer":
        self.query.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.query.__exit__(*exc)
        self.timings.gpu_passes.append({"what": self.what, "seconds": self.query.elapsed / 1e9})


#: Triangles are clipped to the grid's columns grown by this many pixels: what lies outside
#: covers no pixel centre, and huge screen coordinates lose float32 precision on a GPU.
CLIP_MARGIN = 2.0


def grid_triangles(scene: Scene, grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    """Scene triangles in grid coordinates: ((V, 3) float32 vertices, (F, 3) uint32 faces).

    The third coordinate is the one ``grid_to_world`` takes (projective depth for perspective
    grids); the slice mapping is applied per fragment. Triangles reaching outside the grid's
    columns (or behind a perspective eye) are clipped there, in homogeneous coordinates and
    float64, and perspective grids are divided here; depth is never clipped, so every crossing
    of a column is kept. The result is rounded to float32 once: both backends use these exact
    values.
    """
    if len(scene.vertices) >= 2**32:
        raise SlicemapError("scene has too many vertices for 32-bit indices")
    if grid.is_affine:
        inside = _affine_inside(grid, scene.vertices)
        if inside is not None:
            return inside, np.ascontiguousarray(scene.faces, dtype=np.uint32)
    homogeneous = _transform(grid.world_to_grid, scene.vertices)
    q_min = 1.0
    if not grid.is_affine:
        near = float(grid.view.get("near", 0.0)) or float(np.abs(homogeneous[:, 3]).max()) * 1e-3
        # Half the near distance: nearer geometry is in front of the grid anyway (surface
        # ignores it) and would give huge screen coordinates.
        q_min = 0.5 * near
    planes = _column_planes(grid)
    if not grid.is_affine:
        planes = np.vstack([[0.0, 0.0, 0.0, 1.0], planes])  # q >= q_min first
        offsets = np.array([q_min, 0, 0, 0, 0])
    else:
        offsets = np.zeros(4)
    # Plane by plane, elementwise: a BLAS product here spins up threads that fight for the
    # cores (3-5x slower on a loaded 2-core machine) and gains nothing.
    outside = np.stack([_dot4(homogeneous, plane) < offset for plane, offset in zip(planes, offsets)], axis=1)
    if grid.is_affine and not outside.any():
        return homogeneous[:, :3].astype(np.float32), np.ascontiguousarray(scene.faces, dtype=np.uint32)
    corners = homogeneous[scene.faces]
    if not grid.is_affine:
        near_eye = outside[scene.faces][:, :, 0] & (corners[:, :, 3] > 0)
        if near_eye.any():
            log.warning("geometry lies closer than half the near distance (%.4g) to the eye and is "
                        "clipped; solid columns through it may be inverted", q_min)
    for plane, offset in zip(planes, offsets):
        corners = clip_triangles(corners, plane, offset)
    divided = corners[..., :3] / corners[..., 3:4]
    vertices = divided.reshape(-1, 3).astype(np.float32)
    return vertices, np.arange(len(vertices), dtype=np.uint32).reshape(-1, 3)


#: Vertices per block of ``_affine_inside``: its float64 temporaries stay a few MB, which the
#: allocator reuses, instead of fresh pages per call (5.2M triangles took 7x the time of 1.3M).
TRANSFORM_BLOCK = 1 << 17


def _affine_inside(grid: Grid, points: np.ndarray) -> np.ndarray | None:
    """(N, 3) float32 grid coordinates of ``points`` when every one lies within the clip margin
    of an affine grid's columns (nothing to clip), else None. Block by block into reused
    contiguous buffers, with the same elementwise arithmetic, in the same order, as
    ``_transform`` and ``_dot4`` (so the same bits)."""
    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    out = np.empty((n, 3), dtype=np.float32)
    matrix = grid.world_to_grid
    planes = _column_planes(grid)
    size = min(TRANSFORM_BLOCK, max(n, 1))
    xyz, uvwq = np.empty((3, size)), np.empty((4, size))
    term, total = np.empty(size), np.empty(size)
    for start in range(0, n, size):
        k = min(size, n - start)
        x, t, acc = xyz[:, :k], term[:k], total[:k]
        x[...] = pts[start:start + k].T
        for rows, weights in ((uvwq, matrix), (None, planes)):
            for r, weight in enumerate(weights):
                source = x if rows is not None else uvwq[:, :k]
                target = rows[r, :k] if rows is not None else acc
                # ((a0 w0 + a1 w1) + a2 w2) + (a3 w3 | w3), as _transform and _dot4 do it
                np.multiply(source[0], weight[0], out=target)
                np.multiply(source[1], weight[1], out=t)
                target += t
                np.multiply(source[2], weight[2], out=t)
                target += t
                if rows is not None:
                    target += weight[3]
                    continue
                np.multiply(source[3], weight[3], out=t)
                target += t
                if (target < 0.0).any():
                    return None
        out[start:start + k] = uvwq[:3, :k].T
    return out


def _column_planes(grid: Grid) -> np.ndarray:
    """(4, 4) homogeneous planes p . plane >= 0 of the grid's columns, widened by CLIP_MARGIN."""
    m = CLIP_MARGIN
    return np.array([
        [1.0, 0.0, 0.0, m],                   # u >= -m
        [-1.0, 0.0, 0.0, grid.width + m],     # u <= W + m
        [0.0, 1.0, 0.0, m],                   # v >= -m
        [0.0, -1.0, 0.0, grid.height + m],    # v <= H + m
    ])


#: Triangles gathered to float64 (F, 3, 3) at a time for the CPU kernels (~19 MB).
GATHER_BLOCK = 1 << 18


def voxelize_cpu_indexed(vertices: np.ndarray, faces: np.ndarray, grid: Grid, mode: str) -> np.ndarray:
    """``raster_cpu.voxelize_cpu`` over (V, 3) float32 vertices and (F, 3) faces, gathering the
    float64 corners block by block rather than all at once (fragments only OR or XOR bits, so
    the order of blocks does not matter; the result is the same words)."""
    from .raster_cpu import voxelize_cpu

    words = None
    corners = vertices.astype(np.float64)
    for start in range(0, max(len(faces), 1), GATHER_BLOCK):
        triangles = corners[faces[start:start + GATHER_BLOCK]] if len(faces) else np.zeros((0, 3, 3))
        words = voxelize_cpu(triangles, grid.width, grid.height, grid.depth, mode, grid.eye_linear_ratio,
                             grid.column_range, words=words, finish=start + GATHER_BLOCK >= len(faces))
    return words


def _transform(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 3) points -> (N, 4) homogeneous ``matrix @ (x, y, z, 1)``, row by row.

    Elementwise rather than BLAS: the same bits on every machine (no FMA or blocking choices),
    so the same scene and grid give byte-identical slicemaps everywhere.
    """
    pts = np.asarray(points, dtype=np.float64)
    out = np.empty((len(pts), 4))
    for row in range(4):
        m = matrix[row]
        out[:, row] = pts[:, 0] * m[0] + pts[:, 1] * m[1] + pts[:, 2] * m[2] + m[3]
    return out


def _dot4(points: np.ndarray, plane: np.ndarray) -> np.ndarray:
    """(..., 4) homogeneous points . plane, elementwise (see grid_triangles)."""
    return points[..., 0] * plane[0] + points[..., 1] * plane[1] + points[..., 2] * plane[2] + points[..., 3] * plane[3]


def clip_triangles(corners: np.ndarray, plane: np.ndarray, offset: float = 0.0) -> np.ndarray:
    """Clip homogeneous triangles (F, 3, 4) to ``corners @ plane >= offset``; returns (F', 3, 4).

    A triangle with one corner outside becomes two, with two outside becomes one. Homogeneous
    coordinates are linear in world space, so interpolating them along an edge is exact. Each
    cut is computed from (inside corner, outside corner) in that order, so the two triangles
    sharing an edge get bit-identical new vertices and stay watertight.
    """
    distance = _dot4(corners, plane) - offset
    outside = distance < 0
    count = outside.sum(axis=1)
    if not count.any():
        return corners
    keep = [corners[count == 0]]

    def cut(a: np.ndarray, da: np.ndarray, b: np.ndarray, db: np.ndarray) -> np.ndarray:
        t = da / (da - db)  # a inside (da >= 0), b outside (db < 0)
        return a + t[:, None] * (b - a)

    for n_out in (1, 2):
        rows = count == n_out
        if not rows.any():
            continue
        sel, dist, flags = corners[rows], distance[rows], outside[rows]
        # rotate so the odd corner (the outside one, or the inside one) comes first, keeping the winding
        odd = np.argmax(flags if n_out == 1 else ~flags, axis=1)
        order = (odd[:, None] + np.arange(3)[None, :]) % 3
        a, b, c = (np.take_along_axis(sel, order[:, k : k + 1, None], axis=1)[:, 0] for k in range(3))
        da, db, dc = (np.take_along_axis(dist, order[:, k : k + 1], axis=1)[:, 0] for k in range(3))
        if n_out == 1:  # a outside: the quad (ab, b, c, ca) as two triangles
            ab, ca = cut(b, db, a, da), cut(c, dc, a, da)
            keep += [np.stack([ab, b, c], axis=1), np.stack([ab, c, ca], axis=1)]
        else:  # only a inside
            keep.append(np.stack([a, cut(a, da, b, db), cut(a, da, c, dc)], axis=1))
    return np.concatenate(keep, axis=0)


def available_memory() -> int | None:
    """Bytes the kernel says a new allocation can get (MemAvailable), or None if unknown."""
    try:
        with open("/proc/meminfo") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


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

    The pre-pass (``raster_cpu.depth_range_cpu``, numba) runs the sampling rules of ``mode`` on
    the regular grid: surface, from the nearest to the farthest covered fragment in the grid;
    solid, from the first to the last crossing (so every inside voxel centre lies within);
    conservative, the least and greatest depth of any triangle within the closed column
    (``exact.conservative_range_cpu``, so every voxel the regular grid's conservative set has
    lies within). A column spans at least ``raster_cpu.MIN_SPAN`` regular slice; columns with
    no geometry are empty. Both backends then voxelize into exactly these float32 ranges.
    Conservative mode needs an orthographic grid.
    """
    from .raster_cpu import depth_range_cpu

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
        from .exact import conservative_range_cpu

        column_range = conservative_range_cpu(vertices.astype(np.float64)[faces], base.width, base.height,
                                              base.depth)
    else:
        column_range = depth_range_cpu(vertices.astype(np.float64)[faces], base.width, base.height, base.depth,
                                       mode, base.eye_linear_ratio)
    return base.fitted(column_range)


def check_memory(grid: Grid) -> None:
    """Refuse, with the numbers, a grid whose bits cannot fit in memory (before allocating)."""
    needed = grid.words * grid.height * grid.width * 4
    available = available_memory()
    # The words, plus one readback tile and the transform arrays: 1.25x is a safe margin.
    if available is not None and needed * 1.25 > available:
        raise GridError(
            f"a {grid.width}x{grid.height}x{grid.depth} grid needs {needed / 2**30:.1f} GiB, "
            f"{available / 2**30:.1f} GiB available; use a smaller --resolution"
        )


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
    if backend == "cpu":
        with timings.timed("raster"):
            if mode == "conservative" and grid.is_fitted:
                from .exact import conservative_fitted_cpu

                words = conservative_fitted_cpu(vertices.astype(np.float64)[faces], grid.width, grid.height,
                                                grid.depth, grid.column_range)
            elif mode == "conservative":
                from .exact import conservative_cpu

                words = conservative_cpu(vertices.astype(np.float64)[faces], grid.width, grid.height, grid.depth)
            else:
                words = voxelize_cpu_indexed(vertices, faces, grid, mode)
        if progress:
            progress(1, 1)
    elif ctx is not None:
        words = GLVoxelizer.of(ctx).run(vertices, faces, grid, mode, timings, progress)
    else:
        with gl.context() as own_ctx:
            words = GLVoxelizer(own_ctx).run(vertices, faces, grid, mode, timings, progress)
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
    from .raster_cpu import count_fragments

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
            crossings = count_fragments(vertices.astype(np.float64)[faces], view.width, view.height)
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


@dataclass(frozen=True)
class _Pass:
    first_word: int  # first uint32 word (of D/32) this pass writes
    targets: int  # RGBA32UI render targets, 4 words each
    overflow: bool = False  # also writes the overflow flag (see word_span)


#: Render targets up to this many bytes stay with their context between calls (creating them
#: costs 5-10 ms per 1024^2 target on llvmpipe); bigger sets are made and released per call.
CACHED_TARGET_BYTES = 160 * 2**20

#: Conservative triangles whose pixel rectangle fits a point sprite this wide are drawn as
#: points (no geometry shader); capped by GL_POINT_SIZE_RANGE.
MAX_POINT_SIDE = 256

#: Texture unit of a fitted grid's column ranges in conservative mode (the point pass reads
#: corners from unit 1).
RANGE_UNIT = 3

#: Vertices per row of the RGB32F texture the conservative point pass reads corners from.
VERTEX_ROW = 4096

#: Largest image the compute paths write at once: the footprint goes through in bands of
#: rows within it. The image and its readback copy are the memory beyond the words (a streamed
#: band stays near its budget); 128 MiB bands were as fast as 640 MiB ones at 2048^3.
COMPUTE_IMAGE_BYTES = 128 * 2**20

#: A u_span bound that the shaders never reach (the grid's own edge: nothing lies beyond it).
_NO_BOUND = 2**30


class _Targets:
    """RGBA32UI render targets (and the R8UI overflow flag) of at least one size, with their
    framebuffers; the voxelizer draws into their lower-left tile-sized corner."""

    def __init__(self, ctx: Any, size: tuple[int, int]) -> None:
        self.ctx, self.size = ctx, size
        self.textures: list[Any] = []
        self.flag: Any = None
        self.fbos: dict[tuple[int, bool], Any] = {}

    def fbo(self, count: int, overflow: bool) -> Any:
        key = (count, overflow)
        if key not in self.fbos:
            while len(self.textures) < count:
                self.textures.append(self.ctx.texture(self.size, 4, dtype="u4"))
            if overflow and self.flag is None:
                self.flag = self.ctx.texture(self.size, 1, dtype="u1")
            attachments = self.textures[:count] + ([self.flag] if overflow else [])
            gl.bind_default_framebuffer(self.ctx)  # moderngl re-binds the last one used (gl.py)
            self.fbos[key] = self.ctx.framebuffer(color_attachments=attachments)
        return self.fbos[key]

    def nbytes(self, count: int) -> int:
        return self.size[0] * self.size[1] * (16 * count + 1)

    def release(self) -> None:
        gl.release(self.ctx, [*self.textures, *([self.flag] if self.flag is not None else []), *self.fbos.values()])
        self.textures, self.flag, self.fbos = [], None, {}


#: Environment variable that picks the surface and solid path: 'raster' or 'compute'.
SCAN_ENV = "SLICEMAP_GL_SCAN"


def scan_path(ctx: Any) -> str:
    """'compute' or 'raster' for surface and solid modes on ``ctx``: ``$SLICEMAP_GL_SCAN`` when
    set, else 'compute' on software rasterizers and 'raster' on hardware.

    On llvmpipe every small triangle costs its setup, binning and 4x4-block shading whether or
    not it covers a centre (a shader that discards every fragment takes as long as the real
    one); the compute shader tests each triangle's few centres directly. Measured on 2 cores:
    the bunny (69k triangles) solid at 512^3 in 0.08 s through the rasterizer and 0.055 s
    through compute, the dragon (871k) surface at 1024^3 in 0.40 s and 0.22 s. A GPU does the
    setup in fixed-function hardware, so there the paper's path stays until measured otherwise.
    """
    chosen = os.environ.get(SCAN_ENV, "").strip().lower()
    if chosen in ("raster", "compute"):
        return chosen
    if chosen:
        raise GridError(f"${SCAN_ENV} must be 'raster' or 'compute', not {chosen!r}")
    return "compute" if gl.is_software(ctx) else "raster"


def _repeat_top_parity(words: np.ndarray, end: int, footprint: tuple[int, int, int, int]) -> None:
    """Solid words above ``end`` (past the geometry's depth): every crossing lies below them,
    so each column repeats the parity of its slice ``32 end - 1``."""
    if 0 < end < len(words):
        rows, cols = slice(footprint[1], footprint[3]), slice(footprint[0], footprint[2])
        top = words[end - 1, rows, cols] >> np.uint32(WORD_BITS - 1)
        words[end:, rows, cols] = top * np.uint32(0xFFFFFFFF)


class GLVoxelizer:
    """Logic-op voxelization on one GL context; programs are built once per layout and reused.

    ``GLVoxelizer.of(ctx)`` is the context's own (made on first use), so programs and render
    targets carry over between calls; every voxelizer of a context shares one set of cached
    render targets (``ctx._slicemap_targets``).
    """

    def __init__(self, ctx: Any) -> None:
        self.ctx = ctx
        self.logic = gl.LogicOp()
        self.limits = gl.limits(ctx)
        self._programs: dict[tuple, Any] = {}
        point_range = ctx.info.get("GL_POINT_SIZE_RANGE") or (1.0, 1.0)
        #: widest pixel rectangle drawn as a point sprite (0: conservative mode always uses the
        #: geometry shader)
        self.max_point = int(min(MAX_POINT_SIDE, float(point_range[1])))
        if self.max_point < 8:
            self.max_point = 0
        #: compute shaders available (GL 4.3+: image atomics, storage buffers): conservative mode
        #: always takes them, surface and solid when ``scan`` is 'compute'
        self.compute = ctx.version_code >= 430
        #: how surface and solid modes reach the pixel centres: 'raster' (the rasterizer and
        #: logic-op blending, the paper's method) or 'compute' (voxelize_scan.comp.glsl); see
        #: scan_path
        self.scan = scan_path(ctx) if self.compute else "raster"
        #: the path the last ``run`` took: 'compute' or 'raster' (None before the first)
        self.last_path: str | None = None

    @classmethod
    def of(cls, ctx: Any) -> "GLVoxelizer":
        """The voxelizer kept with ``ctx`` (made on first use)."""
        voxelizer = getattr(ctx, "_slicemap_voxelizer", None)
        if voxelizer is None:
            voxelizer = cls(ctx)
            ctx._slicemap_voxelizer = voxelizer
        return voxelizer

    def uses_compute(self, mode: str) -> bool:
        """True when ``run`` tries the compute shaders first for ``mode`` (it falls back to the
        rasterizer when a run reaches outside the image or the context's limits)."""
        return self.compute and (mode == "conservative" or self.scan == "compute")

    def program(self, targets: int, mode: str, fitted: bool = False, overflow: bool = False,
                flag: bool | None = None, stage: str = "triangles") -> Any:
        """The program for one pass. ``overflow``: with the overflow flag (``word_span``).
        Conservative mode only: ``flag`` attaches the flag target (default: ``overflow``);
        ``stage`` is 'triangles' (every triangle through the geometry shader), 'points' (point
        sprites) or 'large' (the geometry shader, only the triangles 'points' leaves)."""
        flag = overflow if flag is None else flag
        key = (targets, mode, fitted, overflow, flag, stage)
        if key not in self._programs:
            if mode == "conservative":
                defines = {"N_TARGETS": targets, "POINTS": int(stage == "points"), "FLAG": int(flag),
                           "OVERFLOW": int(overflow), "FITTED": int(fitted)}
                if stage == "points":
                    stages = {"vertex_shader": gl.shader_source(__file__, "voxelize_conservative_points.vert.glsl",
                                                                {"VERTEX_ROW": VERTEX_ROW})}
                else:
                    stages = {"vertex_shader": gl.shader_source(__file__, "voxelize_conservative.vert.glsl"),
                              "geometry_shader": gl.shader_source(__file__, "voxelize_conservative.geom.glsl",
                                                                  {"CULL_SMALL": int(stage == "large")})}
                self._programs[key] = self.ctx.program(
                    **stages,
                    fragment_shader=gl.shader_source(__file__, "voxelize_conservative.frag.glsl", defines),
                )
            else:
                self._programs[key] = self.ctx.program(
                    vertex_shader=gl.shader_source(__file__, "voxelize.vert.glsl"),
                    fragment_shader=gl.shader_source(
                        __file__, "voxelize.frag.glsl",
                        {"N_TARGETS": targets, "SOLID": int(mode == "solid"), "FITTED": int(fitted),
                         "OVERFLOW": int(overflow)},
                    ),
                )
        return self._programs[key]

    def passes(self, grid: Grid, first: int = 0, end: int | None = None) -> list[_Pass]:
        """Split words [first, end) (default: all D/32) into passes of at most
        GL_MAX_DRAW_BUFFERS targets (<= 8)."""
        per_pass = max(1, min(8, self.limits["max_draw_buffers"]))
        end = grid.words if end is None else end
        out, word = [], first
        while word < end:
            remaining = end - word
            targets = min(per_pass, -(-remaining // 4))
            out.append(_Pass(word, targets))
            word += targets * 4
        return out

    def word_span(self, vertices: np.ndarray, grid: Grid, mode: str) -> list[_Pass] | None:
        """Passes over just the words the geometry's depth range reaches, or None (all words).

        Fragment depths lie between the vertices' (conservative mode: up to its margins), so the
        words a few slices beyond them stay 0 (solid: below; above they are all 1 or all 0 per
        column, like the slice below them). Interpolation can still overshoot on slivers: the
        pass that has a free target also writes a flag wherever a fragment reaches beyond the
        rendered words, and ``run`` renders every word when any is set. Regular orthographic
        grids only (fitted and perspective grids remap depths per fragment).
        """
        words = self.depth_words(vertices, grid)
        if words is None:
            return None
        full = self.passes(grid)
        passes = self.passes(grid, *words)
        if sum(p.targets for p in passes) >= sum(p.targets for p in full):
            return None
        spare = min(range(len(passes)), key=lambda n: passes[n].targets)
        if passes[spare].targets + 1 > self.limits["max_draw_buffers"]:
            return None
        passes[spare] = _Pass(passes[spare].first_word, passes[spare].targets, overflow=True)
        return passes

    @staticmethod
    def depth_words(vertices: np.ndarray, grid: Grid) -> tuple[int, int] | None:
        """Words [first, end) (at least one) that the vertices' depths reach, with a few slices
        to spare; None on fitted and perspective grids (see ``word_span``)."""
        if not grid.is_affine or grid.column_range is not None or grid.eye_linear_ratio != 1.0 or not len(vertices):
            return None
        depth = vertices[:, 2]
        low, high = float(depth.min()), float(depth.max())
        if not (np.isfinite(low) and np.isfinite(high)):
            return None
        slack = 2.0 + 1e-3 * max(abs(low), abs(high), 1.0)
        first = min(max(int(np.floor(low - slack)) // WORD_BITS, 0), grid.words)
        end = min(max(int(np.floor(high + slack)) // WORD_BITS + 1, first), grid.words)
        if end <= first:
            end = min(first + 1, grid.words)
            first = end - 1
        return first, end

    @staticmethod
    def footprint(vertices: np.ndarray, grid: Grid) -> tuple[int, int, int, int]:
        """(u0, v0, u1, v1): the columns [u0, u1) x [v0, v1) any fragment can reach (a pixel's
        centre or, conservative, its square must meet a triangle's bounding box)."""
        if not len(vertices):
            return 0, 0, 0, 0
        low, high = vertices[:, :2].min(axis=0), vertices[:, :2].max(axis=0)
        if not (np.isfinite(low).all() and np.isfinite(high).all()):
            return 0, 0, grid.width, grid.height
        u0, v0 = (int(max(min(np.floor(x) - 1, n), 0)) for x, n in zip(low, (grid.width, grid.height)))
        u1, v1 = (int(max(min(np.ceil(x) + 2, n), 0)) for x, n in zip(high, (grid.width, grid.height)))
        return u0, v0, max(u1, u0), max(v1, v0)

    def targets(self, size: tuple[int, int], count: int) -> tuple[_Targets, bool]:
        """Render targets of at least ``size`` for ``count`` words-targets: (targets, cached).
        Cached ones belong to the context; the others are the caller's to release."""
        ctx = self.ctx
        cached: _Targets | None = getattr(ctx, "_slicemap_targets", None)
        if cached is not None and cached.size[0] >= size[0] and cached.size[1] >= size[1] \
                and cached.nbytes(max(count, len(cached.textures))) <= CACHED_TARGET_BYTES:
            return cached, True
        grown = (max(size[0], cached.size[0]), max(size[1], cached.size[1])) if cached is not None else size
        fresh = _Targets(ctx, grown)
        if fresh.nbytes(count) > CACHED_TARGET_BYTES:
            return _Targets(ctx, size), False
        if cached is not None:
            cached.release()
        ctx._slicemap_targets = fresh
        return fresh, True

    def tiles(self, grid: Grid) -> Iterator[tuple[int, int, int, int]]:
        edge = min(MAX_TILE, self.limits["max_viewport"], self.limits["max_texture_size"])
        for v0 in range(0, grid.height, edge):
            for u0 in range(0, grid.width, edge):
                yield u0, v0, min(edge, grid.width - u0), min(edge, grid.height - v0)

    def run(
        self,
        vertices: np.ndarray,
        faces: np.ndarray,
        grid: Grid,
        mode: str,
        timings: Timings,
        progress: Progress | None = None,
    ) -> np.ndarray:
        """Rasterize; returns words (D/32, H, W) uint32."""
        ctx = self.ctx
        fitted = grid.column_range is not None
        if fitted and mode == "conservative" and max(grid.width, grid.height) > self.limits["max_texture_size"]:
            raise GridError(f"--grid fitted with --mode conservative needs at most {self.limits['max_texture_size']} "
                            f"columns a side on this GL (its ranges are one texture); got {grid.width}x{grid.height}")
        words = np.zeros((grid.words, grid.height, grid.width), dtype=np.uint32)
        if len(faces) == 0:
            return words
        footprint = self.footprint(vertices, grid)
        if self.uses_compute(mode) and self._compute(words, vertices, faces, grid, mode, footprint, timings):
            self.last_path = "compute"
            if progress:
                progress(1, 1)
            return words
        self.last_path = "raster"
        passes = self.word_span(vertices, grid, mode)
        vbo = ibo = points = None
        try:
            with timings.timed("upload"):
                vbo = ctx.buffer(np.ascontiguousarray(vertices, dtype=np.float32))
                ibo = ctx.buffer(faces)
                rows = -(-len(vertices) // VERTEX_ROW)
                if mode == "conservative" and self.max_point and rows <= self.limits["max_texture_size"]:
                    # The point pass reads each triangle's corners from here by index.
                    table = np.zeros((rows * VERTEX_ROW, 3), dtype=np.float32)
                    table[: len(vertices)] = vertices
                    points = ctx.texture((VERTEX_ROW, rows), 3, data=table, dtype="f4")
                    points.filter = (ctx.NEAREST, ctx.NEAREST)
                    del table
            buffers = (vbo, ibo, points)
            if passes is not None and not self._render(words, buffers, grid, mode, passes, footprint, timings, progress):
                log.debug("a fragment reached past the geometry's depth range: rendering every word")
                words[:] = 0
                passes = None
            if passes is None:
                self._render(words, buffers, grid, mode, self.passes(grid), footprint, timings, progress)
        finally:
            for buffer in (vbo, ibo, points):
                if buffer is not None:
                    buffer.release()
        return words

    def _range_texture(self, grid: Grid, unit: int) -> Any:
        """The whole grid's column ranges as an RG32F texture bound at ``unit``; empty columns
        (NaN) become (0, -1), so 'far > near' fails without relying on NaN handling."""
        texture = gl.column_range_texture(self.ctx, grid.column_range, empty=(0.0, -1.0))
        texture.use(location=unit)
        return texture

    def _compute(
        self,
        words: np.ndarray,
        vertices: np.ndarray,
        faces: np.ndarray,
        grid: Grid,
        mode: str,
        footprint: tuple[int, int, int, int],
        timings: Timings,
    ) -> bool:
        """Voxels through compute shaders into ``words``: conservative mode through
        voxelize_conservative.comp.glsl, surface and solid through voxelize_scan.comp.glsl (and,
        solid, voxelize_prefix.comp.glsl). False, with ``words`` all zero, where the grid or mesh
        exceeds the context's limits or a run reached outside the image: the rasterizer path
        is to be used then.

        The footprint goes through in bands of rows, each image at most COMPUTE_IMAGE_BYTES
        (every band visits all triangles; each keeps only its own rows).
        """
        ctx = self.ctx
        span = self.depth_words(vertices, grid) or (0, grid.words)
        layers = span[1] - span[0]
        size = (footprint[2] - footprint[0], footprint[3] - footprint[1])
        if min(size) <= 0:
            return True
        info = ctx.info
        storage = int(info.get("GL_MAX_SHADER_STORAGE_BLOCK_SIZE", 0))
        fitted = grid.column_range is not None  # its ranges go in one texture of the whole grid
        band = min(max(1, COMPUTE_IMAGE_BYTES // (size[0] * layers * 4)), size[1])
        if (max(size[0], band) > self.limits["max_texture_size"]
                or (fitted and max(grid.width, grid.height) > self.limits["max_texture_size"])
                or layers > int(info.get("GL_MAX_ARRAY_TEXTURE_LAYERS", 0))
                or max(faces.nbytes, vertices.nbytes, 4 * len(faces) + 8) > storage):
            return False
        programs = []
        for large in (0, 1):
            key = ("compute", mode, large, fitted)
            if key not in self._programs:
                if mode == "conservative":
                    source = gl.shader_source(__file__, "voxelize_conservative.comp.glsl",
                                              {"LARGE": large, "FITTED": int(fitted)})
                else:
                    source = gl.shader_source(__file__, "voxelize_scan.comp.glsl",
                                              {"LARGE": large, "SOLID": int(mode == "solid"), "FITTED": int(fitted)})
                self._programs[key] = ctx.compute_shader(source)
            programs.append(self._programs[key])
        if mode == "solid" and ("prefix",) not in self._programs:
            self._programs[("prefix",)] = ctx.compute_shader(gl.shader_source(__file__, "voxelize_prefix.comp.glsl"))
        resources = []
        try:
            if fitted:
                resources.append(self._range_texture(grid, RANGE_UNIT))
                for program in programs:
                    program["u_range"].value = RANGE_UNIT
            with timings.timed("upload"):
                vbo = ctx.buffer(np.ascontiguousarray(vertices, dtype=np.float32))
                ibo = ctx.buffer(faces)
                queue = ctx.buffer(reserve=4 * (2 + len(faces)))
                image = ctx.texture_array((size[0], band, layers), 1, dtype="u4")
                resources += [vbo, ibo, queue, image]
            block = None
            for v0 in range(footprint[1], footprint[3], band):
                rows = min(band, footprint[3] - v0)
                origin = (footprint[0], v0)
                with timings.timed("upload"):
                    gl.clear_texture(image)
                    queue.write(np.zeros(2, dtype=np.uint32))
                with timings.timed("raster"):
                    vbo.bind_to_storage_buffer(0)
                    ibo.bind_to_storage_buffer(1)
                    queue.bind_to_storage_buffer(2)
                    image.bind_to_image(0, read=True, write=True)
                    for program in programs:
                        program["u_origin"].value = origin
                        program["u_size"].value = (size[0], rows)
                        program["u_layers"].value = layers
                        program["u_first_word"].value = span[0]
                        program["u_grid"].value = (float(grid.width), float(grid.height))
                        program["u_depth"].value = grid.depth
                        if mode != "conservative":
                            program["u_eye_ratio"].value = grid.eye_linear_ratio
                    programs[0]["u_count"].value = len(faces)
                    groups = -(-len(faces) // 64)
                    with timings.gpu_timed(ctx, f"{mode} compute rows {v0}+{rows}"):
                        programs[0].run(min(groups, 65535), -(-groups // 65535))
                    ctx.memory_barrier()
                    overflow, large = np.frombuffer(queue.read(size=8), dtype=np.uint32)
                    if large:
                        with timings.gpu_timed(ctx, f"{mode} compute rows {v0}+{rows}, {int(large)} large triangles"):
                            programs[1].run(min(int(large), 65535), -(-int(large) // 65535))
                        ctx.memory_barrier()
                        overflow = np.frombuffer(queue.read(size=4), dtype=np.uint32)[0]
                    if mode == "solid" and not overflow:
                        prefix = self._programs[("prefix",)]
                        prefix["u_size"].value = (size[0], rows)
                        prefix["u_layers"].value = layers
                        with timings.gpu_timed(ctx, f"prefix rows {v0}+{rows}"):
                            prefix.run(-(-size[0] // 8), -(-rows // 8))
                        ctx.memory_barrier()
                    ctx.finish()
                if overflow:
                    log.debug("a compute run reached outside the image: using the rasterizer path")
                    words[:] = 0
                    return False
                with timings.timed("readback"):
                    if (size[0], rows) == (grid.width, grid.height):
                        image.read_into(words[span[0] : span[1]])
                        continue
                    if block is None:
                        block = np.empty((layers, band, size[0]), dtype=np.uint32)
                    image.read_into(block)
                    words[span[0] : span[1], v0 : v0 + rows, footprint[0] : footprint[2]] = block[:, :rows]
            if mode == "solid":
                _repeat_top_parity(words, span[1], footprint)
        finally:
            for resource in reversed(resources):
                resource.release()
        return True

    def _render(
        self,
        words: np.ndarray,
        buffers: tuple[Any, Any, Any],
        grid: Grid,
        mode: str,
        passes: list[_Pass],
        footprint: tuple[int, int, int, int],
        timings: Timings,
        progress: Progress | None,
    ) -> bool:
        """Draw ``passes`` tile by tile into ``words``; False when the overflow flag is set."""
        ctx = self.ctx
        vbo, ibo, points = buffers
        solid, conservative = mode == "solid", mode == "conservative"
        fitted = grid.column_range is not None
        tiles = list(self.tiles(grid))
        tile_w = max(t[2] for t in tiles)
        tile_h = max(t[3] for t in tiles)
        targets, cached = self.targets((tile_w, tile_h), max(p.targets for p in passes))
        readback = np.empty(tile_w * tile_h * 4, dtype=np.uint32)
        flags = np.empty(tile_w * tile_h, dtype=np.uint8)
        last = passes[-1]
        rendered = (passes[0].first_word, min(last.first_word + 4 * last.targets, grid.words))
        span = (rendered[0] * WORD_BITS if rendered[0] > 0 else -_NO_BOUND,
                rendered[1] * WORD_BITS if rendered[1] < grid.words else _NO_BOUND)
        total, done = len(passes) * len(tiles), 0
        range_tex = None
        vaos: list[Any] = []
        try:
            if fitted and conservative:
                # conservative columns read their range by global column (the common GLSL)
                range_tex = self._range_texture(grid, RANGE_UNIT)
            elif fitted:
                # (near, far) per column as RG32F, one tile at a time. Empty columns (NaN) become
                # (0, -1): 'far > near' fails for them without relying on the driver's NaN handling.
                ranges = np.array(grid.column_range, dtype=np.float32)
                empty = np.isnan(ranges[0])
                ranges[0][empty], ranges[1][empty] = 0.0, -1.0
                ranges = np.ascontiguousarray(np.moveaxis(ranges, 0, -1))  # (H, W, 2)
                range_tex = ctx.texture((tile_w, tile_h), 2, dtype="f4")
                range_tex.filter = (ctx.NEAREST, ctx.NEAREST)
            for slab in passes:
                # flagged: the pass has the flag target (overflow bit; in the point pass, also
                # the bit that says some triangle is left to the geometry shader).
                flagged = slab.overflow or (points is not None and slab.targets < self.limits["max_draw_buffers"])
                if points is not None:
                    stages = [self.program(slab.targets, mode, fitted, slab.overflow, flagged, stage)
                              for stage in ("points", "large")]
                    vaos.append(ctx.vertex_array(stages[0], [(ibo, "3u", "in_face")]))
                    vaos.append(ctx.vertex_array(stages[1], [(vbo, "3f", "in_grid")], index_buffer=ibo,
                                                 index_element_size=4))
                    for program in stages:
                        program["u_max_point"].value = float(self.max_point)
                    stages[0]["u_vertices"].value = 1
                else:
                    stages = [self.program(slab.targets, mode, fitted, slab.overflow)]
                    vaos.append(ctx.vertex_array(stages[0], [(vbo, "3f", "in_grid")], index_buffer=ibo,
                                                 index_element_size=4))
                draws = list(zip(stages, vaos[-len(stages):]))
                for program in stages:
                    program["u_first_slice"].value = slab.first_word * WORD_BITS
                    program["u_depth"].value = grid.depth
                    if not conservative:
                        program["u_eye_ratio"].value = grid.eye_linear_ratio
                    if slab.overflow:
                        program["u_span"].value = span
                fbo = targets.fbo(slab.targets, flagged)
                for u0, v0, tw, th in tiles:
                    # Only the columns geometry can reach are cleared and read back; the tile's
                    # transform (viewport, u_tile) stays the whole tile's.
                    x0, y0 = max(footprint[0] - u0, 0), max(footprint[1] - v0, 0)
                    x1, y1 = min(footprint[2] - u0, tw), min(footprint[3] - v0, th)
                    if x1 > x0 and y1 > y0:
                        region = (x0, y0, x1 - x0, y1 - y0)
                        flag = flags[: region[2] * region[3]].reshape(region[3], region[2])
                        with timings.timed("raster"):
                            fbo.use()
                            ctx.disable(ctx.DEPTH_TEST | ctx.CULL_FACE | ctx.BLEND)
                            # z is 0 anyway; depth clamp too, so no driver ever clips a crossing.
                            self.logic.depth_clamp(True)
                            self.logic.off()
                            fbo.clear(0, 0, 0, 0, viewport=region)
                            ctx.viewport = (0, 0, tw, th)
                            if range_tex is not None and conservative:
                                range_tex.use(location=RANGE_UNIT)
                                for program in stages:
                                    program["u_range"].value = RANGE_UNIT
                            elif range_tex is not None:
                                # texel (x, y) of the tile is column (u0 + x, v0 + y): rows go up
                                # like the render target's, so gl_FragCoord addresses it directly.
                                block = np.ascontiguousarray(ranges[v0 : v0 + th, u0 : u0 + tw])
                                range_tex.write(block.tobytes(), viewport=(0, 0, tw, th))
                                range_tex.use(location=0)
                                stages[0]["u_range"].value = 0
                            for program in stages:
                                program["u_tile"].value = (float(u0), float(v0), float(tw), float(th))
                            self.logic.set("xor" if solid else "or")
                            what = (f"{mode} words {slab.first_word}+{4 * slab.targets} "
                                    f"tile {u0},{v0}")
                            if points is not None:
                                points.use(location=1)
                                stages[0]["u_marker"].value = (float(x0), float(y0))
                                ctx.enable(ctx.PROGRAM_POINT_SIZE)
                                with timings.gpu_timed(ctx, f"{what} points"):
                                    draws[0][1].render(ctx.POINTS)
                                ctx.disable(ctx.PROGRAM_POINT_SIZE)
                                large = True
                                if flagged:
                                    ctx.finish()
                                    fbo.read_into(flag, viewport=region, components=1, attachment=slab.targets,
                                                  dtype="u1")
                                    large = bool(np.bitwise_and(flag, 2).any())
                                if large:
                                    with timings.gpu_timed(ctx, f"{what} geometry shader"):
                                        draws[1][1].render(ctx.TRIANGLES)
                            else:
                                with timings.gpu_timed(ctx, what):
                                    draws[0][1].render(ctx.TRIANGLES)
                            self.logic.off()
                            ctx.finish()
                        with timings.timed("readback"):
                            rx, ry, rw, rh = region
                            if slab.overflow:
                                fbo.read_into(flag, viewport=region, components=1, attachment=slab.targets, dtype="u1")
                                if np.bitwise_and(flag, 1).any():
                                    return False
                            block = readback[: rh * rw * 4].reshape(rh, rw, 4)
                            rows, cols = slice(v0 + ry, v0 + ry + rh), slice(u0 + rx, u0 + rx + rw)
                            for t in range(slab.targets):
                                # into one preallocated buffer: no new bytes object per target
                                fbo.read_into(block, viewport=region, components=4, attachment=t, dtype="u4")
                                first = slab.first_word + 4 * t
                                count = min(4, grid.words - first)
                                words[first : first + count, rows, cols] = np.moveaxis(block[:, :, :count], 2, 0)
                    done += 1
                    if progress:
                        progress(done, total)
            if solid:
                _repeat_top_parity(words, rendered[1], footprint)
        finally:
            gl.release(ctx, vaos + ([range_tex] if range_tex is not None else []))
            if not cached:
                targets.release()
        return True
