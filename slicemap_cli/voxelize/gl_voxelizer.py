"""The GL backend: one ``GLVoxelizer`` per context picks a path for each run and delegates.

Conservative mode, and surface and solid where ``scan_path`` says 'compute', try the compute
shaders first (``gl_compute``); the rasterizer path (``gl_raster``) takes every other run and
every run the compute path hands back (a grid or mesh beyond the context's limits, a bit
outside the image). Both paths start from ``prepare.grid_triangles``' float32 vertices and
follow the sampling rules of ``cpu``. What a context keeps between runs (its voxelizer, the
render targets) is in its ``gl.session``.
"""
from __future__ import annotations

import logging
import os
from typing import Any

import numpy as np

from .. import gl
from ..errors import GridError
from ..grid import Grid
from ..timings import Progress, Timings
from .gl_common import Footprint, depth_words, footprint
from .gl_compute import ComputePath
from .gl_raster import Pass, RasterPath

log = logging.getLogger(__name__)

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


class GLVoxelizer:
    """Logic-op voxelization on one GL context; programs are built once per layout and reused.

    ``GLVoxelizer.of(ctx)`` is the context's own (made on first use), so programs and render
    targets carry over between calls; every voxelizer of a context shares one set of cached
    render targets (``gl.session(ctx).targets``).
    """

    def __init__(self, ctx: Any) -> None:
        self.ctx = ctx
        self.limits = gl.limits(ctx)
        #: the rasterizer path: passes, tiles, render targets, its programs
        self.raster_path = RasterPath(ctx, self.limits)
        #: the compute-shader path and its programs
        self.compute_path = ComputePath(ctx, self.limits)
        #: compute shaders available (GL 4.3+: image atomics, storage buffers): conservative mode
        #: always takes them, surface and solid when ``scan`` is 'compute'
        self.compute = ctx.version_code >= 430
        #: how surface and solid modes reach the pixel centres: 'raster' (the rasterizer and
        #: logic-op blending, the paper's method) or 'compute' (scan.comp.glsl); see scan_path
        self.scan = scan_path(ctx) if self.compute else "raster"
        #: the path the last ``run`` took: 'compute' or 'raster' (None before the first)
        self.last_path: str | None = None

    @classmethod
    def of(cls, ctx: Any) -> "GLVoxelizer":
        """The voxelizer kept with ``ctx`` (made on first use)."""
        session = gl.session(ctx)
        if session.voxelizer is None:
            session.voxelizer = cls(ctx)
        return session.voxelizer

    def uses_compute(self, mode: str) -> bool:
        """True when ``run`` tries the compute shaders first for ``mode`` (it falls back to the
        rasterizer when a run reaches outside the image or the context's limits)."""
        return self.compute and (mode == "conservative" or self.scan == "compute")

    depth_words = staticmethod(depth_words)
    footprint = staticmethod(footprint)

    def word_span(self, vertices: np.ndarray, grid: Grid, mode: str) -> list[Pass] | None:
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
        return self.raster_path.span_passes(grid, words)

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
        with self.raster_path.buffers(vertices, faces, mode, timings) as buffers:
            if passes is not None and not self._render(words, buffers, grid, mode, passes, footprint, timings,
                                                       progress):
                log.debug("a fragment reached past the geometry's depth range: rendering every word")
                words[:] = 0
                passes = None
            if passes is None:
                self._render(words, buffers, grid, mode, self.raster_path.passes(grid), footprint, timings, progress)
        return words

    def run_resident(self, buffers: tuple[Any, Any], counts: tuple[int, int], extent: np.ndarray, grid: Grid,
                     mode: str, timings: Timings) -> np.ndarray | None:
        """``run`` on geometry already on the GPU: ``buffers`` (vertex buffer of float32 grid
        coordinates, index buffer of uint32 triangles), ``counts`` (vertices, faces) and
        ``extent`` (2, 3) grid-space bounds that hold every vertex (for the footprint and the
        words). Regular and fitted grids, surface and solid (and conservative through compute);
        None where it cannot run so (the caller then uploads the vertices and calls ``run``)."""
        if mode == "conservative" and not self.compute:
            return None
        if (grid.column_range is not None and mode == "conservative"
                and max(grid.width, grid.height) > self.limits["max_texture_size"]):
            return None  # ``run`` says why (its ranges are one texture)
        words = np.zeros((grid.words, grid.height, grid.width), dtype=np.uint32)
        if counts[1] == 0:
            return words
        sizes = (np.empty((counts[0], 3), np.float32), np.empty((counts[1], 3), np.uint32))
        box = self.footprint(extent, grid)
        if self.uses_compute(mode):
            span = self.depth_words(extent, grid) or (0, grid.words)
            if self.compute_path.run(words, sizes[0], sizes[1], grid, mode, box, span, timings, buffers):
                self.last_path = "compute"
                return words
            if mode == "conservative":
                return None
        self.last_path = "raster"
        passes = self.word_span(extent, grid, mode)
        with self.raster_path.buffers(sizes[0], sizes[1], mode, timings, buffers) as bound:
            if passes is not None and not self._render(words, bound, grid, mode, passes, box, timings, None):
                words[:] = 0
                passes = None
            if passes is None:
                self._render(words, bound, grid, mode, self.raster_path.passes(grid), box, timings, None)
        return words

    def _render(self, words: np.ndarray, buffers: tuple[Any, Any, Any], grid: Grid, mode: str, passes: list[Pass],
                footprint: Footprint, timings: Timings, progress: Progress | None) -> bool:
        """The rasterizer path (``RasterPath.render``); False when the overflow flag is set."""
        return self.raster_path.render(words, buffers, grid, mode, passes, footprint, timings, progress)

    def _compute(self, words: np.ndarray, vertices: np.ndarray, faces: np.ndarray, grid: Grid, mode: str,
                 footprint: Footprint, timings: Timings) -> bool:
        """The compute path (``ComputePath.run``) over the words the geometry reaches (all of
        them on fitted and perspective grids); False, with ``words`` all zero, where the
        rasterizer path is to be used."""
        span = self.depth_words(vertices, grid) or (0, grid.words)
        return self.compute_path.run(words, vertices, faces, grid, mode, footprint, span, timings)
