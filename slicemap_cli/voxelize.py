"""Scene + grid -> Slicemap, on headless GL or on the CPU.

Both backends follow the same sampling rules (see ``raster_cpu``): pixel-centre coverage, the
fragment's depth w in grid units, surface = bit floor(w) OR-combined, solid = bits of the slices
whose centres lie beyond w XOR-combined. On a fitted grid (``fit_grid``) w is first remapped
into the fragment's column range, with the same float32 ranges on both backends. The triangles
are moved into grid coordinates once, in float64, then rounded to float32; both backends see
exactly those float32 positions.
"""
from __future__ import annotations

import logging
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
    """Seconds per stage, filled in as a run goes."""

    stages: dict[str, float] = field(default_factory=dict)

    def add(self, stage: str, seconds: float) -> None:
        self.stages[stage] = self.stages.get(stage, 0.0) + seconds

    def timed(self, stage: str) -> "_Timer":
        return _Timer(self, stage)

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
    homogeneous = _transform(grid.world_to_grid, scene.vertices)
    q_min = 1.0
    if not grid.is_affine:
        near = float(grid.view.get("near", 0.0)) or float(np.abs(homogeneous[:, 3]).max()) * 1e-3
        # Half the near distance: nearer geometry is in front of the grid anyway (surface
        # ignores it) and would give huge screen coordinates.
        q_min = 0.5 * near
    m = CLIP_MARGIN
    planes = np.array([
        [1.0, 0.0, 0.0, m],                   # u >= -m
        [-1.0, 0.0, 0.0, grid.width + m],     # u <= W + m
        [0.0, 1.0, 0.0, m],                   # v >= -m
        [0.0, -1.0, 0.0, grid.height + m],    # v <= H + m
    ])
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


def fit_grid(scene: Scene, grid: Grid, mode: str = "surface") -> Grid:
    """``grid`` fitted to ``scene``: each column's D slices span just its geometry's depth.

    The pre-pass (``raster_cpu.depth_range_cpu``, numba) runs the sampling rules of ``mode`` on
    the regular grid: surface, from the nearest to the farthest covered fragment in the grid;
    solid, from the first to the last crossing (so every inside voxel centre lies within). A
    column spans at least ``raster_cpu.MIN_SPAN`` regular slice; columns with no geometry are
    empty. Both backends then voxelize into exactly these float32 ranges.

    Raises
    ------
    GridError
        ``mode`` is 'conservative' (not supported on fitted grids yet).
    """
    from .raster_cpu import depth_range_cpu

    if mode == "conservative":
        raise GridError("--grid fitted does not support --mode conservative yet; use --grid regular")
    if mode not in ("surface", "solid"):
        raise SlicemapError(f"unknown mode {mode!r} (known: surface, solid)")
    base = grid.base()
    # Only the ranges are held here, not the grid's bits (a streamed grid may exceed memory):
    # (2, H, W) float32 out, and three (H, W) 8-byte planes while fitting.
    needed = 32 * base.width * base.height
    available = available_memory()
    if available is not None and needed * 1.25 > available:
        raise GridError(f"fitting a {base.width}x{base.height} grid's column ranges needs {needed / 2**30:.1f} GiB, "
                        f"{available / 2**30:.1f} GiB available; use a smaller --resolution")
    vertices, faces = grid_triangles(scene, base)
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
        'conservative': every voxel whose box touches a triangle (regular orthographic grids).
    backend : {'gl', 'cpu'}
        'gl' rasterizes on a headless EGL context (``ctx``, or one made and released here);
        'cpu' runs the exact same rules in numba.
    timings : Timings, optional
        Receives seconds per stage (upload, raster, readback).
    progress : callable(done, total), optional
        Called after each pass/tile.
    """
    if mode not in VOXEL_MODES:
        raise SlicemapError(f"unknown mode {mode!r} (known: {', '.join(VOXEL_MODES)})")
    if backend not in BACKENDS:
        raise SlicemapError(f"unknown backend {backend!r} (known: {', '.join(BACKENDS)})")
    if mode == "conservative" and not grid.is_affine:
        raise GridError("--mode conservative needs an orthographic grid (not --eye/--look-at)")
    if mode == "conservative" and grid.is_fitted:
        raise GridError("--grid fitted does not support --mode conservative yet; use --grid regular")
    check_memory(grid)
    timings = timings if timings is not None else Timings()
    with timings.timed("transform"):
        vertices, faces = grid_triangles(scene, grid)
    if backend == "cpu":
        from .raster_cpu import voxelize_cpu

        with timings.timed("raster"):
            triangles = vertices.astype(np.float64)[faces]
            if mode == "conservative":
                from .exact import conservative_cpu

                words = conservative_cpu(triangles, grid.width, grid.height, grid.depth)
            else:
                words = voxelize_cpu(triangles, grid.width, grid.height, grid.depth, mode, grid.eye_linear_ratio,
                                     grid.column_range)
        if progress:
            progress(1, 1)
    elif ctx is not None:
        words = GLVoxelizer(ctx).run(vertices, faces, grid, mode, timings, progress)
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


class GLVoxelizer:
    """Logic-op voxelization on one GL context; programs are built once per layout and reused."""

    def __init__(self, ctx: Any) -> None:
        self.ctx = ctx
        self.logic = gl.LogicOp()
        self.limits = gl.limits(ctx)
        self._programs: dict[tuple[int, str, bool], Any] = {}

    def program(self, targets: int, mode: str, fitted: bool = False) -> Any:
        key = (targets, mode, fitted)
        if key not in self._programs:
            if mode == "conservative":
                self._programs[key] = self.ctx.program(
                    vertex_shader=gl.shader_source(__file__, "voxelize_conservative.vert.glsl"),
                    geometry_shader=gl.shader_source(__file__, "voxelize_conservative.geom.glsl"),
                    fragment_shader=gl.shader_source(
                        __file__, "voxelize_conservative.frag.glsl", {"N_TARGETS": targets}
                    ),
                )
            else:
                self._programs[key] = self.ctx.program(
                    vertex_shader=gl.shader_source(__file__, "voxelize.vert.glsl"),
                    fragment_shader=gl.shader_source(
                        __file__, "voxelize.frag.glsl",
                        {"N_TARGETS": targets, "SOLID": int(mode == "solid"), "FITTED": int(fitted)},
                    ),
                )
        return self._programs[key]

    def passes(self, grid: Grid) -> list[_Pass]:
        """Split D/32 words into passes of at most GL_MAX_DRAW_BUFFERS targets (<= 8)."""
        per_pass = max(1, min(8, self.limits["max_draw_buffers"]))
        out, word = [], 0
        while word < grid.words:
            remaining = grid.words - word
            targets = min(per_pass, -(-remaining // 4))
            out.append(_Pass(word, targets))
            word += targets * 4
        return out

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
        import moderngl

        ctx = self.ctx
        solid = mode == "solid"
        fitted = grid.column_range is not None
        if fitted and mode not in ("surface", "solid"):
            raise GridError(f"--grid fitted does not support --mode {mode}")
        words = np.zeros((grid.words, grid.height, grid.width), dtype=np.uint32)
        if len(faces) == 0:
            return words
        with timings.timed("upload"):
            vbo = ctx.buffer(np.ascontiguousarray(vertices, dtype=np.float32))
            ibo = ctx.buffer(faces)
        passes, tiles = self.passes(grid), list(self.tiles(grid))
        tile_w = max(t[2] for t in tiles)
        tile_h = max(t[3] for t in tiles)
        readback = np.empty(tile_w * tile_h * 4, dtype=np.uint32)
        total, done = len(passes) * len(tiles), 0
        range_tex = None
        try:
            if fitted:
                # (near, far) per column as RG32F, one tile at a time. Empty columns (NaN) become
                # (0, -1): 'far > near' fails for them without relying on the driver's NaN handling.
                ranges = np.array(grid.column_range, dtype=np.float32)
                empty = np.isnan(ranges[0])
                ranges[0][empty], ranges[1][empty] = 0.0, -1.0
                ranges = np.ascontiguousarray(np.moveaxis(ranges, 0, -1))  # (H, W, 2)
                range_tex = ctx.texture((tile_w, tile_h), 2, dtype="f4")
                range_tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
            for slab in passes:
                program = self.program(slab.targets, mode, fitted)
                vao = ctx.vertex_array(program, [(vbo, "3f", "in_grid")], index_buffer=ibo, index_element_size=4)
                targets = [ctx.texture((tile_w, tile_h), 4, dtype="u4") for _ in range(slab.targets)]
                fbo = ctx.framebuffer(color_attachments=targets)
                try:
                    program["u_first_slice"].value = slab.first_word * WORD_BITS
                    program["u_depth"].value = grid.depth
                    if mode != "conservative":
                        program["u_eye_ratio"].value = grid.eye_linear_ratio
                    for u0, v0, tw, th in tiles:
                        with timings.timed("raster"):
                            fbo.use()
                            ctx.disable(moderngl.DEPTH_TEST | moderngl.CULL_FACE | moderngl.BLEND)
                            # z is 0 anyway; depth clamp too, so no driver ever clips a crossing.
                            self.logic.depth_clamp(True)
                            self.logic.off()
                            fbo.clear(0, 0, 0, 0)
                            ctx.viewport = (0, 0, tw, th)
                            program["u_tile"].value = (float(u0), float(v0), float(tw), float(th))
                            if range_tex is not None:
                                # texel (x, y) of the tile is column (u0 + x, v0 + y): rows go up
                                # like the render target's, so gl_FragCoord addresses it directly.
                                block = np.ascontiguousarray(ranges[v0 : v0 + th, u0 : u0 + tw])
                                range_tex.write(block.tobytes(), viewport=(0, 0, tw, th))
                                range_tex.use(location=0)
                                program["u_range"].value = 0
                            self.logic.set("xor" if solid else "or")
                            vao.render(moderngl.TRIANGLES)
                            self.logic.off()
                            ctx.finish()
                        with timings.timed("readback"):
                            block = readback[: th * tw * 4].reshape(th, tw, 4)
                            for t in range(slab.targets):
                                # into one preallocated buffer: no new bytes object per target
                                fbo.read_into(block, viewport=(0, 0, tw, th), components=4, attachment=t, dtype="u4")
                                first = slab.first_word + 4 * t
                                count = min(4, grid.words - first)
                                words[first : first + count, v0 : v0 + th, u0 : u0 + tw] = np.moveaxis(block[:, :, :count], 2, 0)
                        done += 1
                        if progress:
                            progress(done, total)
                finally:
                    gl.release(ctx, [vao, *targets, fbo])
        finally:
            vbo.release()
            ibo.release()
            if range_tex is not None:
                range_tex.release()
        return words
