"""The rasterizer path of the GL voxelizer: the paper's method.

Each pass draws the triangles into up to 8 RGBA32UI render targets (4 words of a column's
D/32 each) with logic-op blending (``raster.frag.glsl``): OR (surface: one bit per fragment) or
XOR (solid: the bits of every slice whose centre lies beyond the fragment). Conservative
mode draws each triangle's pixel rectangle, as a point sprite where it fits one
(``conservative_points.vert.glsl``) and through the geometry shader otherwise
(``conservative.geom.glsl``); ``conservative.frag.glsl`` sets every voxel the triangle touches
in the column. Grids wider than a render target go tile by tile; passes that cover only the
geometry's words carry an overflow flag, and ``GLVoxelizer.run`` renders every word when it
is set.

``RasterPath.render`` is one such draw of a set of passes over every tile; ``_Render`` holds
the state of one call and names its steps (range texture, a pass's programs, one tile's draw,
its readback).
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Any, Iterator

import numpy as np

from .. import gl
from ..grid import WORD_BITS, Grid
from ..timings import Progress, Timings
from .gl_common import RANGE_UNIT, Footprint, range_texture, repeat_top_parity, shader

#: Largest render target edge: 8 RGBA32UI targets of 2048^2 are 512 MiB per pass.
MAX_TILE = 2048

#: Render targets up to this many bytes stay with their context between calls (creating them
#: costs 5-10 ms per 1024^2 target on llvmpipe); bigger sets are made and released per call.
CACHED_TARGET_BYTES = 160 * 2**20

#: Conservative triangles whose pixel rectangle fits a point sprite this wide are drawn as
#: points (no geometry shader); capped by GL_POINT_SIZE_RANGE.
MAX_POINT_SIDE = 256

#: Vertices per row of the RGB32F texture the conservative point pass reads corners from.
VERTEX_ROW = 4096

#: A u_span bound that the shaders never reach (the grid's own edge: nothing lies beyond it).
_NO_BOUND = 2**30

#: (u0, v0, width, height) of a tile in the grid's columns.
Tile = tuple[int, int, int, int]

#: (x, y, width, height) of the part of a tile geometry can reach, in the tile's pixels.
Region = tuple[int, int, int, int]


@dataclass(frozen=True)
class Pass:
    first_word: int  # first uint32 word (of D/32) this pass writes
    targets: int  # RGBA32UI render targets, 4 words each
    overflow: bool = False  # also writes the overflow flag (see GLVoxelizer.word_span)


class Targets:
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


class RasterPath:
    """Programs, render targets and passes of the rasterizer path on one context."""

    def __init__(self, ctx: Any, limits: dict[str, int]) -> None:
        self.ctx = ctx
        self.logic = gl.LogicOp()
        self.limits = limits
        self._programs: dict[tuple, Any] = {}
        point_range = ctx.info.get("GL_POINT_SIZE_RANGE") or (1.0, 1.0)
        #: widest pixel rectangle drawn as a point sprite (0: conservative mode always uses the
        #: geometry shader)
        self.max_point = int(min(MAX_POINT_SIDE, float(point_range[1])))
        if self.max_point < 8:
            self.max_point = 0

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
                    stages = {"vertex_shader": shader("conservative_points.vert.glsl", {"VERTEX_ROW": VERTEX_ROW})}
                else:
                    stages = {"vertex_shader": shader("conservative.vert.glsl"),
                              "geometry_shader": shader("conservative.geom.glsl",
                                                        {"CULL_SMALL": int(stage == "large")})}
                self._programs[key] = self.ctx.program(
                    **stages,
                    fragment_shader=shader("conservative.frag.glsl", defines),
                )
            else:
                self._programs[key] = self.ctx.program(
                    vertex_shader=shader("raster.vert.glsl"),
                    fragment_shader=shader(
                        "raster.frag.glsl",
                        {"N_TARGETS": targets, "SOLID": int(mode == "solid"), "FITTED": int(fitted),
                         "OVERFLOW": int(overflow)},
                    ),
                )
        return self._programs[key]

    def passes(self, grid: Grid, first: int = 0, end: int | None = None) -> list[Pass]:
        """Split words [first, end) (default: all D/32) into passes of at most
        GL_MAX_DRAW_BUFFERS targets (<= 8)."""
        per_pass = max(1, min(8, self.limits["max_draw_buffers"]))
        end = grid.words if end is None else end
        out, word = [], first
        while word < end:
            remaining = end - word
            targets = min(per_pass, -(-remaining // 4))
            out.append(Pass(word, targets))
            word += targets * 4
        return out

    def span_passes(self, grid: Grid, words: tuple[int, int]) -> list[Pass] | None:
        """Passes over words [first, end) only, one of them with the overflow flag; None when
        they would not save a target or no pass has a target to spare for the flag."""
        full = self.passes(grid)
        passes = self.passes(grid, *words)
        if sum(p.targets for p in passes) >= sum(p.targets for p in full):
            return None
        spare = min(range(len(passes)), key=lambda n: passes[n].targets)
        if passes[spare].targets + 1 > self.limits["max_draw_buffers"]:
            return None
        passes[spare] = Pass(passes[spare].first_word, passes[spare].targets, overflow=True)
        return passes

    def targets(self, size: tuple[int, int], count: int) -> tuple[Targets, bool]:
        """Render targets of at least ``size`` for ``count`` words-targets: (targets, cached).
        Cached ones belong to the context (its ``gl.session``); the others are the caller's
        to release."""
        ctx = self.ctx
        session = gl.session(ctx)
        cached: Targets | None = session.targets
        if cached is not None and cached.size[0] >= size[0] and cached.size[1] >= size[1] \
                and cached.nbytes(max(count, len(cached.textures))) <= CACHED_TARGET_BYTES:
            return cached, True
        grown = (max(size[0], cached.size[0]), max(size[1], cached.size[1])) if cached is not None else size
        fresh = Targets(ctx, grown)
        if fresh.nbytes(count) > CACHED_TARGET_BYTES:
            return Targets(ctx, size), False
        if cached is not None:
            cached.release()
        session.targets = fresh
        return fresh, True

    def tiles(self, grid: Grid) -> Iterator[Tile]:
        edge = min(MAX_TILE, self.limits["max_viewport"], self.limits["max_texture_size"])
        for v0 in range(0, grid.height, edge):
            for u0 in range(0, grid.width, edge):
                yield u0, v0, min(edge, grid.width - u0), min(edge, grid.height - v0)

    @contextlib.contextmanager
    def buffers(self, vertices: np.ndarray, faces: np.ndarray, mode: str,
                timings: Timings, resident: tuple[Any, Any] | None = None) -> Iterator[tuple[Any, Any, Any]]:
        """(vertex buffer, index buffer, corner texture or None) for ``render``, released on exit.

        The corner texture is for conservative mode's point pass, which reads each triangle's
        corners from it by index; None when there is no point pass. ``resident``: (vertex
        buffer, index buffer) already on the GPU (an animated frame posed there; surface and
        solid only), kept on exit."""
        ctx = self.ctx
        vbo = ibo = points = None
        if resident is not None:
            yield resident[0], resident[1], None
            return
        try:
            with timings.timed("upload"):
                vbo = ctx.buffer(np.ascontiguousarray(vertices, dtype=np.float32))
                ibo = ctx.buffer(faces)
                rows = -(-len(vertices) // VERTEX_ROW)
                if mode == "conservative" and self.max_point and rows <= self.limits["max_texture_size"]:
                    table = np.zeros((rows * VERTEX_ROW, 3), dtype=np.float32)
                    table[: len(vertices)] = vertices
                    points = ctx.texture((VERTEX_ROW, rows), 3, data=table, dtype="f4")
                    points.filter = (ctx.NEAREST, ctx.NEAREST)
                    del table
            yield vbo, ibo, points
        finally:
            for buffer in (vbo, ibo, points):
                if buffer is not None:
                    buffer.release()

    def render(
        self,
        words: np.ndarray,
        buffers: tuple[Any, Any, Any],
        grid: Grid,
        mode: str,
        passes: list[Pass],
        footprint: Footprint,
        timings: Timings,
        progress: Progress | None,
    ) -> bool:
        """Draw ``passes`` tile by tile into ``words``; False when the overflow flag is set."""
        job = _Render(self, words, buffers, grid, mode, passes, footprint, timings)
        total, done = len(passes) * len(job.tiles), 0
        try:
            job.make_range_texture()
            for slab in passes:
                draw = job.bind_pass(slab)
                for tile in job.tiles:
                    region = job.region(tile)
                    if region is not None:
                        job.draw_tile(slab, draw, tile, region)
                        if not job.read_tile(slab, draw, tile, region):
                            return False
                    done += 1
                    if progress:
                        progress(done, total)
            if job.solid:
                repeat_top_parity(words, job.rendered[1], footprint)
        finally:
            job.release()
        return True


@dataclass
class _PassDraw:
    """One pass's programs (the point stage first, when there is one), their vertex arrays,
    its framebuffer and whether that has the flag target."""

    stages: list[Any]
    vaos: list[Any]
    fbo: Any
    flagged: bool


class _Render:
    """The state of one ``RasterPath.render`` call; its methods are the steps."""

    def __init__(self, path: RasterPath, words: np.ndarray, buffers: tuple[Any, Any, Any], grid: Grid, mode: str,
                 passes: list[Pass], footprint: Footprint, timings: Timings) -> None:
        self.path, self.ctx = path, path.ctx
        self.words, self.grid, self.mode, self.footprint, self.timings = words, grid, mode, footprint, timings
        self.vbo, self.ibo, self.points = buffers
        self.solid, self.conservative = mode == "solid", mode == "conservative"
        self.fitted = grid.column_range is not None
        self.tiles = list(path.tiles(grid))
        self.tile_size = (max(t[2] for t in self.tiles), max(t[3] for t in self.tiles))
        self.targets, self.cached = path.targets(self.tile_size, max(p.targets for p in passes))
        self.readback = np.empty(self.tile_size[0] * self.tile_size[1] * 4, dtype=np.uint32)
        self.flags = np.empty(self.tile_size[0] * self.tile_size[1], dtype=np.uint8)
        last = passes[-1]
        #: words [first, end) the passes write
        self.rendered = (passes[0].first_word, min(last.first_word + 4 * last.targets, grid.words))
        #: slices [first, end) beyond which a fragment sets the overflow flag
        self.span = (self.rendered[0] * WORD_BITS if self.rendered[0] > 0 else -_NO_BOUND,
                     self.rendered[1] * WORD_BITS if self.rendered[1] < grid.words else _NO_BOUND)
        self.range_tex: Any = None
        self.ranges: np.ndarray | None = None
        self.vaos: list[Any] = []

    def make_range_texture(self) -> None:
        """A fitted grid's ranges: conservative columns read theirs by global column (the
        common GLSL), from one texture of the whole grid; the others from a tile-sized texture
        written tile by tile (``draw_tile``)."""
        if self.fitted and self.conservative:
            self.range_tex = range_texture(self.ctx, self.grid, RANGE_UNIT)
        elif self.fitted:
            # (near, far) per column as RG32F, one tile at a time. Empty columns (NaN) become
            # (0, -1): 'far > near' fails for them without relying on the driver's NaN handling.
            ranges = np.array(self.grid.column_range, dtype=np.float32)
            empty = np.isnan(ranges[0])
            ranges[0][empty], ranges[1][empty] = 0.0, -1.0
            self.ranges = np.ascontiguousarray(np.moveaxis(ranges, 0, -1))  # (H, W, 2)
            self.range_tex = self.ctx.texture(self.tile_size, 2, dtype="f4")
            self.range_tex.filter = (self.ctx.NEAREST, self.ctx.NEAREST)

    def bind_pass(self, slab: Pass) -> _PassDraw:
        """The programs, vertex arrays, uniforms and framebuffer of one pass."""
        ctx, path, grid = self.ctx, self.path, self.grid
        # flagged: the pass has the flag target (overflow bit; in the point pass, also the bit
        # that says some triangle is left to the geometry shader).
        flagged = slab.overflow or (self.points is not None and slab.targets < path.limits["max_draw_buffers"])
        if self.points is not None:
            stages = [path.program(slab.targets, self.mode, self.fitted, slab.overflow, flagged, stage)
                      for stage in ("points", "large")]
            self.vaos.append(ctx.vertex_array(stages[0], [(self.ibo, "3u", "in_face")]))
            self.vaos.append(ctx.vertex_array(stages[1], [(self.vbo, "3f", "in_grid")], index_buffer=self.ibo,
                                              index_element_size=4))
            for program in stages:
                program["u_max_point"].value = float(path.max_point)
            stages[0]["u_vertices"].value = 1
        else:
            stages = [path.program(slab.targets, self.mode, self.fitted, slab.overflow)]
            self.vaos.append(ctx.vertex_array(stages[0], [(self.vbo, "3f", "in_grid")], index_buffer=self.ibo,
                                              index_element_size=4))
        vaos = self.vaos[-len(stages):]
        for program in stages:
            program["u_first_slice"].value = slab.first_word * WORD_BITS
            program["u_depth"].value = grid.depth
            if not self.conservative:
                program["u_eye_ratio"].value = grid.eye_linear_ratio
            if slab.overflow:
                program["u_span"].value = self.span
        return _PassDraw(stages, vaos, self.targets.fbo(slab.targets, flagged), flagged)

    def region(self, tile: Tile) -> Region | None:
        """The part of ``tile`` geometry can reach, or None. Only those columns are cleared and
        read back; the tile's transform (viewport, u_tile) stays the whole tile's."""
        u0, v0, tw, th = tile
        footprint = self.footprint
        x0, y0 = max(footprint[0] - u0, 0), max(footprint[1] - v0, 0)
        x1, y1 = min(footprint[2] - u0, tw), min(footprint[3] - v0, th)
        if x1 > x0 and y1 > y0:
            return x0, y0, x1 - x0, y1 - y0
        return None

    def flag_view(self, region: Region) -> np.ndarray:
        """The flag readback buffer, shaped (height, width) for ``region``."""
        return self.flags[: region[2] * region[3]].reshape(region[3], region[2])

    def draw_tile(self, slab: Pass, draw: _PassDraw, tile: Tile, region: Region) -> None:
        """Clear ``region`` of the pass's targets and draw every triangle into ``tile``."""
        ctx, logic = self.ctx, self.path.logic
        u0, v0, tw, th = tile
        with self.timings.timed("raster"):
            draw.fbo.use()
            ctx.disable(ctx.DEPTH_TEST | ctx.CULL_FACE | ctx.BLEND)
            # z is 0 anyway; depth clamp too, so no driver ever clips a crossing.
            logic.depth_clamp(True)
            logic.off()
            draw.fbo.clear(0, 0, 0, 0, viewport=region)
            ctx.viewport = (0, 0, tw, th)
            self._bind_ranges(draw.stages, tile)
            for program in draw.stages:
                program["u_tile"].value = (float(u0), float(v0), float(tw), float(th))
            logic.set("xor" if self.solid else "or")
            what = (f"{self.mode} words {slab.first_word}+{4 * slab.targets} "
                    f"tile {u0},{v0}")
            if self.points is not None:
                self._draw_points_then_large(slab, draw, region, what)
            else:
                with self.timings.gpu_timed(ctx, what):
                    draw.vaos[0].render(ctx.TRIANGLES)
            logic.off()
            gl.finish(ctx)

    def _bind_ranges(self, stages: list[Any], tile: Tile) -> None:
        if self.range_tex is not None and self.conservative:
            self.range_tex.use(location=RANGE_UNIT)
            for program in stages:
                program["u_range"].value = RANGE_UNIT
        elif self.range_tex is not None:
            # texel (x, y) of the tile is column (u0 + x, v0 + y): rows go up like the render
            # target's, so gl_FragCoord addresses it directly.
            u0, v0, tw, th = tile
            block = np.ascontiguousarray(self.ranges[v0 : v0 + th, u0 : u0 + tw])
            self.range_tex.write(block.tobytes(), viewport=(0, 0, tw, th))
            self.range_tex.use(location=0)
            stages[0]["u_range"].value = 0

    def _draw_points_then_large(self, slab: Pass, draw: _PassDraw, region: Region, what: str) -> None:
        """Conservative mode: every triangle as a point sprite, then through the geometry
        shader the ones too large for one (all of them unless the flag target says none)."""
        ctx = self.ctx
        self.points.use(location=1)
        draw.stages[0]["u_marker"].value = (float(region[0]), float(region[1]))
        ctx.enable(ctx.PROGRAM_POINT_SIZE)
        with self.timings.gpu_timed(ctx, f"{what} points"):
            draw.vaos[0].render(ctx.POINTS)
        ctx.disable(ctx.PROGRAM_POINT_SIZE)
        large = True
        if draw.flagged:
            gl.finish(ctx)
            flag = self.flag_view(region)
            draw.fbo.read_into(flag, viewport=region, components=1, attachment=slab.targets, dtype="u1")
            large = bool(np.bitwise_and(flag, 2).any())
        if large:
            with self.timings.gpu_timed(ctx, f"{what} geometry shader"):
                draw.vaos[1].render(ctx.TRIANGLES)

    def read_tile(self, slab: Pass, draw: _PassDraw, tile: Tile, region: Region) -> bool:
        """Copy ``region`` of the pass's targets into the words; False when the overflow flag
        is set there (nothing copied)."""
        u0, v0 = tile[:2]
        grid, words, fbo = self.grid, self.words, draw.fbo
        with self.timings.timed("readback"):
            rx, ry, rw, rh = region
            if slab.overflow:
                flag = self.flag_view(region)
                fbo.read_into(flag, viewport=region, components=1, attachment=slab.targets, dtype="u1")
                if np.bitwise_and(flag, 1).any():
                    return False
            block = self.readback[: rh * rw * 4].reshape(rh, rw, 4)
            rows, cols = slice(v0 + ry, v0 + ry + rh), slice(u0 + rx, u0 + rx + rw)
            for t in range(slab.targets):
                # into one preallocated buffer: no new bytes object per target
                fbo.read_into(block, viewport=region, components=4, attachment=t, dtype="u4")
                first = slab.first_word + 4 * t
                count = min(4, grid.words - first)
                words[first : first + count, rows, cols] = np.moveaxis(block[:, :, :count], 2, 0)
        return True

    def release(self) -> None:
        gl.release(self.ctx, self.vaos + ([self.range_tex] if self.range_tex is not None else []))
        if not self.cached:
            self.targets.release()
